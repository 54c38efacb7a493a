"""Parameter sweeps: many runs of one scenario, on local processes or a Dask cluster.

Modules: :mod:`~mascot_mj.sweep.spec` (sweep files to validated cases),
:mod:`~mascot_mj.sweep.executors` (local processes, Dask), :mod:`~mascot_mj.sweep.case` (one
case on a worker), :mod:`~mascot_mj.sweep.run` (the sweep folder: resume, results.csv) and
:mod:`~mascot_mj.sweep.summary` (summary.png). This package imports nothing heavy itself, so a
worker process can set its thread variables before torch loads.

>>> from mascot_mj.sweep.spec import load_sweep
>>> from mascot_mj.sweep.executors import make_executor
>>> from mascot_mj.sweep.run import run_sweep
>>> sweep, warnings = load_sweep("congestion-contacts")
>>> len(sweep.cases)
60
>>> with make_executor("local", workers=2) as executor:  # doctest: +SKIP
...     outcome = run_sweep(sweep, "runs/cc", executor=executor)
"""
