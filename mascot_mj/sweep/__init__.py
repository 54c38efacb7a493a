"""Parameter sweeps: many runs of one scenario, on local processes or a Dask cluster.

>>> from mascot_mj.sweep import load_sweep
>>> sweep, warnings = load_sweep("pipelines/sweeps/congestion-contacts.toml")  # doctest: +SKIP
>>> len(sweep.cases)  # doctest: +SKIP
60
"""
