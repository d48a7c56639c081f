"""One execution layer for studies, sweeps and explorations.

- :mod:`toolkit.execution.engine`: engines that run jobs (dicts with a unique ``id``) and
  yield one outcome per job as it finishes: in this process, on local processes or on a Dask
  cluster, batched, with a bounded number in flight, surviving dying workers and reporting a
  lost scheduler (``EngineLost``);
- :mod:`toolkit.execution.store`: the result store (one SQLite database per folder, every row
  checked, damaged records moved aside and run again, versions recorded) and the table made
  from it (Parquet parts appended per run, or CSV);
- :mod:`toolkit.execution.tasks`: the studies' tasks (a key, a function, JSON parameters),
  run on an engine and stored in the store, a folder held by one run at a time.
- :mod:`toolkit.execution.threads`: the one-thread limits of the numerical libraries (BLAS,
  OpenMP) that the engines, the command line and the core's small matrices run under.

The layer knows nothing of meshes, scenes or estimates: the sweeps (:mod:`toolkit.sweep`) and
the studies (:mod:`toolkit.studies`) sit on it, never the other way round.
"""
