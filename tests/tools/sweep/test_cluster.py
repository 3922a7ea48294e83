"""The embedded cluster's worker processes run with the cluster's settings."""
from __future__ import annotations

from distributed import Client

from tools.sweep.cluster import CLUSTER_CONFIG, local_cluster


def _settings(keys: list[str]) -> dict:
    import dask
    return {k: dask.config.get(k) for k in keys}


def test_worker_processes_get_the_cluster_config():
    """The settings reach a worker *process* (the Nanny passes the config to its child), not
    just the client's process: otherwise the workers keep their 20 ms tick and profiler."""
    with local_cluster(1) as cl, Client(cl) as client:
        seen = client.run(_settings, list(CLUSTER_CONFIG))
    assert len(seen) == 1
    assert next(iter(seen.values())) == CLUSTER_CONFIG
