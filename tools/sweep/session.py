"""One sweep from spec to outputs: cluster up, cases run and stored, figures and sweep.json.

Library entry point behind ``trike sweep`` (and the benchmark/tests)::

    result = run_session(spec, ResultStore(out), scheduler=None, workers=2)
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from tools.progress import Progress
from tools.sweep.boundary import coarse_amplitudes
from tools.sweep.case import project_version
from tools.sweep.cluster import open_client
from tools.sweep.engine import SweepRun, run_sweep
from tools.sweep.report import sweep_object
from tools.sweep.spec import SweepSpec, effective_laws
from tools.sweep.store import ResultStore, clean_temporaries


def run_session(spec: SweepSpec, store: ResultStore, scheduler: str | None = None, workers: int | None = None,
                quiet: bool = False, client=None) -> dict:
    """Run ``spec`` into ``store`` and write the outputs; returns the sweep.json object.
    ``client``: an already open ``distributed.Client`` (then ``scheduler``/``workers`` are unused)."""
    version = project_version()
    store.create()
    clean_temporaries(store)
    with Progress("sweep", total=None, quiet=quiet) as bar:
        if client is not None:
            sw = run_sweep(spec, client, store, version, bar)
            cluster = "given client"
        else:
            with open_client(scheduler, workers) as (c, cluster):
                bar.message(f"sweep: {cluster}; results in {store.parts}")
                sw = run_sweep(spec, c, store, version, bar)
    return write_outputs(spec, sw, version, cluster)


def write_outputs(spec: SweepSpec, sw: SweepRun, version: str, cluster: str) -> dict:
    out = sw.store.out
    rows = sorted(sw.rows.values(), key=lambda r: (r["maneuver"], r["law"], r["speed_mps"], r["amplitude_deg"]))
    outputs = {"results": str(sw.store.write_results(rows)), "parts": str(sw.store.parts)}
    boundary = [s.result() for s in sw.searches]
    laws = list(effective_laws(spec))
    from tools.sweep.figures import plot_boundary, plot_heatmaps
    caption = f"trike sweep {spec.source} - trike {version} - {cluster}"
    if boundary:
        outputs["boundary_png"] = str(plot_boundary(boundary, laws, out / "boundary.png", caption))
    amps = set(spec.amplitudes) | (set(coarse_amplitudes(*spec.bracket, spec.coarse_points)) if spec.boundary
                                   else set())
    for p in plot_heatmaps(rows, laws, amps, out):
        outputs[p.stem] = str(p)
    outputs["sweep_json"] = str(out / "sweep.json")
    result = sweep_object(spec.as_dict(), version, cluster, rows, boundary, sw.ran, sw.reused,
                          sw.engine_failures, outputs)
    tmp = out / ".sweep.json.tmp"
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, Path(outputs["sweep_json"]))
    return result
