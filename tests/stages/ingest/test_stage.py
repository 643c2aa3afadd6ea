"""The ingest stage contract: run(take, config) -> layer, metrics, provenance, determinism."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.core.config import load_config
from pipeline.core.errors import InputError
from pipeline.core.take import Take
from stages.ingest import provenance_for, run
from usd_out.stage import is_up_to_date, read_provenance

REPO_ROOT = Path(__file__).resolve().parents[3]


def test_run_writes_layer_metrics_and_provenance(synthetic_c3d, tmp_path):
    """Write markers.usdc and the ingest metrics; record config and input hash for up-to-date checks."""
    config = load_config()
    source = synthetic_c3d(nan_gaps=[(2, 0), (3, 0), (4, 0)])
    take = Take.for_source(source, tmp_path)
    take.write_metrics("solve", {"kept": True})
    [layer] = run(take, config)
    metrics = json.loads(take.metrics_path.read_text())
    assert metrics["solve"] == {"kept": True}  # other stages' sections survive
    gaps = metrics["ingest"]["markers"]
    assert gaps["LFHD"] == {"missing_share": 0.025, "longest_gap_frames": 3, "longest_gap_s": 0.03, "gap_count": 1}
    assert metrics["ingest"]["longest_gap_marker"] == "LFHD"
    provenance = read_provenance(layer)
    assert provenance.stage == "ingest" and set(provenance.config) == {"ingest", "markers"}
    assert is_up_to_date(layer, provenance_for(take, config))
    assert not is_up_to_date(layer, provenance_for(take, config.replace("ingest", up="z")))
    source.write_bytes(source.read_bytes()[:-4] + b"\x00\x00\x80\x3f")  # one changed sample
    assert not is_up_to_date(layer, provenance_for(take, config))


def test_run_is_deterministic(synthetic_c3d, tmp_path):
    """Write byte-identical layers for the same input and config."""
    config = load_config()
    source = synthetic_c3d()
    first = run(Take.for_source(source, tmp_path / "a"), config)[0].read_bytes()
    second = run(Take.for_source(source, tmp_path / "b"), config)[0].read_bytes()
    assert first == second


def test_run_needs_a_recording(tmp_path):
    """Refuse a take without a source recording."""
    with pytest.raises(InputError, match="needs a recording"):
        run(Take.from_directory(tmp_path / "take"), load_config())


def test_benchmark_runs(real_c3d):
    """Run bench/ingest.py once on a short real take and get its JSON table."""
    source = real_c3d("cmu_85_02.c3d")
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "bench" / "ingest.py"), "--file", str(source), "--repeat", "1", "--json"],
        capture_output=True, text=True, timeout=120, cwd=REPO_ROOT,
    )
    assert result.returncode == 0, result.stderr
    table = json.loads(result.stdout)
    assert table["frames"] == 810 and table["markers"] == 41
    assert set(table["frames_per_second"]) >= {"raw ezc3d read", "stage: read + normalise + write"}
    assert table["ratio_stage_to_raw"] > 0
