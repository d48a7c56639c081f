"""Dataset-scale validation: meshes x reference points x settings, on one machine or a Dask
cluster (``touchpatch sweep SPEC.toml``), over the execution layer (:mod:`toolkit.execution`).

- :mod:`~toolkit.sweep.spec`: the sweep spec, read from TOML and checked;
- :mod:`~toolkit.sweep.plan`: reference points chosen (and stored) per mesh, the spec expanded
  into one job per scene;
- :mod:`~toolkit.sweep.worker`: a scene evaluated on a worker, its meshes and ray-casting
  scenes cached in bounded memory;
- :mod:`~toolkit.sweep.run`: :func:`run_sweep`, what is not yet stored computed on an engine,
  every row stored as it arrives, the table appended, the report written;
- :mod:`~toolkit.sweep.report`: the summary report, from a few columns of the table;
- :mod:`~toolkit.sweep.cli`: the command and its exit status.

Imports flow one way: spec <- plan <- run <- cli, the worker and the report beside them.
"""

from .plan import MeshPlan, Plan, PointsError, plan_sweep, scene_id
from .run import SweepOutcome, make_engine, run_sweep
from .spec import SweepSpec, SweepSpecError, parse_sweep_spec, validate_sweep_spec

__all__ = ["MeshPlan", "Plan", "PointsError", "SweepOutcome", "SweepSpec", "SweepSpecError", "make_engine",
           "parse_sweep_spec", "plan_sweep", "run_sweep", "scene_id", "validate_sweep_spec"]
