"""Data with exact truth, for tests, benchmarks and the demo (beside the layers of DESIGN.md: it may import
``dic`` and ``tracking``; nothing in ``dic``, ``tracking``, ``metrics`` or ``pipeline``'s engine imports it,
only the demo).

Modules
-------
- `synthetic.speckle`: analytic speckle (Gaussian blobs integrated over each pixel), displacement fields
  with exact values and gradients (translation, affine, rotation, quadratic, sinusoid), image pairs.
- `synthetic.scene`: the kinematic granular scene (disks mapped affinely with a squeezed box).
- `synthetic.compaction`: the mechanical compaction experiment (soft plane-stress neo-Hookean FE grains and
  rigid disks squeezed by a piston, frictionless penalty contact, quasi-static energy minimisation), its
  exact truth (truth.h5 with a run's ``/summary`` names, force log) and frames rendered from the FE map.
"""
