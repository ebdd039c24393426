"""Studies: everything that reads scenario files, runs studies and writes results.

The application layer: above the mathematics and the scenario factories, below
the command line (:mod:`sparselqg.cli`). Its modules, in the order the data flows
through them:

* :mod:`~sparselqg.studies.cases`: a scenario file (TOML, ``.npz`` matrices) or a
  built-in scenario's name, read into a run;
* :mod:`~sparselqg.studies.tables`: a file's TOML tables checked against their
  schemas, errors prefixed with the key they concern;
* :mod:`~sparselqg.studies.experiment`: the paper's four cases and a scenario
  file's run: design, simulate, summarise;
* :mod:`~sparselqg.studies.sweep`: a sweep file's grid of runs, for every seed,
  resumable;
* :mod:`~sparselqg.studies.compare`: the group lasso against the sensor schedules
  at equal sensing budgets;
* :mod:`~sparselqg.studies.engine`: the one loop that runs a study's tasks, in
  this process or on Dask (progress, failures, lost workers);
* :mod:`~sparselqg.studies.metrics`: the numbers a study keeps of a design;
* :mod:`~sparselqg.studies.report` and :mod:`~sparselqg.studies.plots`:
  ``report.md`` and the figures;
* :mod:`~sparselqg.studies.outputs`: results folders (staged, replaced whole,
  marked) and atomic writes.

Nothing is imported here, so that Dask and matplotlib load only when a study
needs them. Two helpers live outside: :mod:`sparselqg._signals` (the stopping
signals; standard library only) is a support module, since outputs, the engine
and the command line all use it; :mod:`sparselqg.argtypes` (the types of the
command-line options) belongs to the command line, the one user of argparse.
"""
