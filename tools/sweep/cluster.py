"""Where a sweep's cases run: a Dask cluster.

Default: an embedded ``LocalCluster`` of worker processes, one per core, one thread
each (the closed loop is pure-Python, CPU-bound: threads would share the GIL), no
dashboard. ``--scheduler ADDRESS`` or ``DASK_SCHEDULER_ADDRESS`` connects to an
existing cluster instead (``dask scheduler`` / ``dask worker ADDRESS``); its workers
must run this project's code (same venv, or the same version installed).
"""
from __future__ import annotations

import contextlib
import logging
import os
import warnings
from typing import Iterator

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
# What the embedded cluster turns down, for pure-Python, CPU-bound cases on few cores. Each
# is a periodic callback in every process (scheduler + client, each worker), and together
# they kept 19 % of a core busy on an idle 2-worker cluster here (measured with each
# process's CPU time over 10 s idle), time taken from the cases: 2.9 % with these settings.
# - the worker's statistical profiler samples the task thread's stack every 10 ms from the
#   event-loop thread (GIL time taken from the case);
# - the event loop's tick (every 20 ms) only detects a blocked loop for a warning;
# - the system monitor (every 500 ms: CPU, memory, disk and network counters) feeds the
#   dashboard, which the embedded cluster does not start;
# - the memory monitor (every 100 ms) guards the workers' memory limit: 1 s still does.
# Workers of an external cluster take the same settings from their environment, e.g.
# DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False, DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL=1s.
CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}


def machine_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def local_cluster(n_workers: int, processes: bool = True):
    """The embedded cluster: ``n_workers`` x 1 thread, no dashboard."""
    import dask
    from distributed import LocalCluster
    with warnings.catch_warnings(), dask.config.set(CLUSTER_CONFIG):
        # the scheduler's HTTP endpoint (health checks) moves off :8787 when another cluster
        # on the machine has it; that is fine, and not worth a warning
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        # CRITICAL only: a worker that loses its scheduler while the sweep stops (Ctrl-C) logs
        # a heartbeat traceback; case errors reach the client through the futures anyway
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes,
                            dashboard_address=None, silence_logs=logging.CRITICAL)


@contextlib.contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None,
                connect_timeout: float = 20.0) -> Iterator[tuple[object, str]]:
    """A ``distributed.Client`` and a one-line description of the cluster."""
    from distributed import Client

    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address:
        try:
            client = Client(address, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        try:
            n = len(client.scheduler_info().get("workers", {}))
            yield client, f"scheduler {address} ({n} workers)"
        finally:
            client.close()
        return
    n = workers or machine_cores()
    cluster = local_cluster(n)
    client = Client(cluster)
    try:
        yield client, f"embedded LocalCluster ({n} worker processes x 1 thread)"
    finally:
        client.close()
        cluster.close()
