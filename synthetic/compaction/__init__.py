"""The mechanical compaction experiment: a simulated packing of soft (FE) and rigid grains squeezed by a
piston, with its exact truth and scanner-like frames (issue 10).

```python
from synthetic.compaction import ExperimentSpec, simulate
exp = simulate(ExperimentSpec(kappa=0.5, n_particles=40, box_mm=(170.0, 130.0), n_steps=30), cache_dir=".cache")
layout = exp.layout(px_per_mm=4.0)
exp.write_frames("frames/", layout); exp.write_force_log("force.csv"); exp.write_truth("truth.h5", layout)
```

Modules: `mesh` (graded disk meshes), `material` (plane-stress incompressible neo-Hookean P1 elements),
`contact` (smooth frictionless penalty contact), `solver` (the system and its damped Newton solve),
`packing` (the initial jammed packing), `experiment` (spec, simulation, exact state), `truth` (contacts,
observables, truth.h5, force log), `render` (frames from the FE map).
"""

from synthetic.compaction.experiment import CODE_VERSION, MAX_FILL, Experiment, ExperimentSpec, simulate
from synthetic.compaction.render import Layout, RenderStyle, make_layout

__all__ = ["ExperimentSpec", "Experiment", "simulate", "Layout", "RenderStyle", "make_layout", "MAX_FILL",
           "CODE_VERSION"]
