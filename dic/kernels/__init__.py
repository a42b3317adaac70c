"""numba kernels: pure functions of arrays and scalars (DESIGN.md layer 1).

Orchestration (validation, batching, fallbacks) lives in :mod:`dic`, not here.
"""
