"""`trike stability`: the CLI over firmware_py.stability, its plot in tools/bench/figures."""
import argparse
import json

import pytest

from tools.bench import stability


def test_cli_json(capsys, tmp_path):
    p = argparse.ArgumentParser()
    stability.add_arguments(p)
    plot = tmp_path / "region.png"
    assert stability.run(p.parse_args(["--speed", "13.9", "20", "--json", "--plot", str(plot)])) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["k_max"] == pytest.approx(18.32, abs=0.005)
    assert out["paper_bound"] == pytest.approx(-44.47, abs=0.005)
    assert len(out["eigenvalues"]) == 2 and len(out["results"]) == 2
    assert out["results"][1]["k_max"] == pytest.approx(13.00, abs=0.005)
    assert plot.stat().st_size > 1000
