"""Offline learning: runs of a learner on a simulated body, stored in SQLite, resumable, on local processes
or a Dask cluster; experiments over grids of runs; the paper's figures from the stored runs."""
