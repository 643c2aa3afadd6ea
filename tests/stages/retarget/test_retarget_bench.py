"""bench/retarget.py runs end to end on 2 frames per take and prints its JSON report."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from pipeline.core.body import DEFAULT_MODEL_PATH

BENCH = Path(__file__).resolve().parents[3] / "bench" / "retarget.py"


def test_retarget_benchmark_runs_for_two_frames(capsys):
    """Run the benchmark on 2 frames: every rig reported, all 24 joints mapped."""
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("needs pipeline/assets/body_default.npz (not built yet)")
    spec = importlib.util.spec_from_file_location("bench_retarget", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--frames", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {"body", "anny"} <= set(report["rigs"])
    for rig in report["rigs"].values():
        assert rig["mapped"] == 24 and rig["frames"] == 2
