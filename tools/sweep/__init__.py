"""``trike sweep``: many closed-loop runs on a Dask cluster.

spec (what to run) -> case (one run and its key) -> engine (Dask futures, grouped tasks,
boundary searches) -> task (what a worker runs) -> store (one Parquet part per case) ->
report / figures (sweep.json, boundary.png, heat maps); session ties them, cli is the adapter.
"""
