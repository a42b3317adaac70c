"""Layer 5 of DESIGN.md: the ``dic-run`` command and the particle pipeline that wires dic, tracking and metrics."""
