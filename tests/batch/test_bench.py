"""bench/batch.py runs end to end on a tiny batch."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_batch_reports_throughput_for_two_frames():
    """Run the batch benchmark on 2 takes of 2 frames with 1 worker and read its JSON."""
    done = subprocess.run(
        [sys.executable, str(REPO_ROOT / "bench" / "batch.py"), "--takes", "2", "--frames", "1:2", "--workers", "1", "--json"],
        capture_output=True, text=True, timeout=300, cwd=REPO_ROOT,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["takes"] == 2 and [r["workers"] for r in report["runs"]] == [1]
    run = report["runs"][0]
    assert run["takes_per_min"] > 0 and run["frames_per_s"] > 0 and run["batch_s"] > 0
    assert report["overhead_per_take_s"] is not None
