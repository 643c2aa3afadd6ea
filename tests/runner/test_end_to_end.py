"""`pipeline run` end to end on a real take: ../shared/data/c3d/cmu_85_02.c3d, first 240 frames."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from testdata import shared_file
from pipeline.core.config import load_config
from pipeline.app.runner import run_take

pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402

from usd_out.compose import sublayer_paths  # noqa: E402
from usd_out.validate import validate_layer  # noqa: E402

FRAMES = "1:240"


def _statuses(summary):
    return {name: st["status"] for name, st in summary["stages"].items()}


@pytest.mark.shared
def test_cmu_85_02_installed_stages_then_up_to_date_then_stale(tmp_path):
    """Run the installed stages (no garment: the next test has one) on 240 real frames via the CLI;
    re-run (all up to date); change an ingest key (everything re-runs); check every layer."""
    source = shared_file("c3d/cmu_85_02.c3d")
    base = [sys.executable, "-m", "pipeline", "run", str(source), "--out", str(tmp_path), "--frames", FRAMES,
            "--garment", "none", "--json"]
    first = subprocess.run(base, capture_output=True, text=True, timeout=3000)
    assert first.returncode == 0, first.stderr
    summary = json.loads(first.stdout)
    assert _statuses(summary) == {"ingest": "ran", "solve": "ran", "simulate": "off", "retarget": "off"}
    assert summary["frames"] == 240 and summary["fps"] == 120.0
    root = tmp_path / "cmu_85_02" / "cmu_85_02.usda"
    stage = Usd.Stage.Open(str(root))
    assert stage.GetTimeCodesPerSecond() == 120.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 240.0)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and stage.GetDefaultPrim().GetName() == "Take"
    for layer in (root, *sublayer_paths(root)):
        assert validate_layer(layer) == [], layer

    again = subprocess.run(base, capture_output=True, text=True, timeout=3000)
    assert again.returncode == 0, again.stderr
    assert set(_statuses(json.loads(again.stdout)).values()) <= {"up to date", "off"}
    assert again.stderr == ""  # --json: the JSON on stdout, nothing else anywhere

    stale = subprocess.run(base + ["--set", "ingest.zero_is_missing=false"], capture_output=True, text=True, timeout=3000)
    assert stale.returncode == 0, stale.stderr
    assert _statuses(json.loads(stale.stdout))["ingest"] == "ran"
    assert all(st in ("ran", "off") for st in _statuses(json.loads(stale.stdout)).values())


@pytest.mark.shared
@pytest.mark.slow
def test_cmu_85_02_solve_residuals_and_exports(tmp_path):
    """Solve 240 real frames: residuals plausible, the body layer drives the mesh, exports written."""
    source = shared_file("c3d/cmu_85_02.c3d")
    summary = run_take(source, tmp_path, load_config(), frames=FRAMES, garment="none", exports=("amass", "bvh"))
    assert _statuses(summary)["solve"] == "ran"
    assert 0.0 < summary["residual_median_mm"] < 30.0
    assert summary["residual_p95_mm"] >= summary["residual_median_mm"]
    from pipeline.app.exports import load_amass
    from usd_out.body import read_body_layer

    body = read_body_layer(tmp_path / "cmu_85_02" / "body.usdc")
    assert body.frame_count == 240 and body.fitted_markers is not None
    amass = load_amass(summary["exports"]["amass"])
    assert amass.poses.shape == (240, 72)
    # A solve-only config change re-runs the solve and keeps ingest.
    summary = run_take(source, tmp_path, load_config(overrides=["solve.jitter_threshold=0.2"]), frames=FRAMES,
                       garment="none")
    assert _statuses(summary)["ingest"] == "up to date" and _statuses(summary)["solve"] == "ran"


@pytest.mark.shared
@pytest.mark.slow
def test_cmu_85_02_with_the_default_garment(tmp_path):
    """Simulate the default garment on 240 real frames: a garment layer in the root, penetration reported."""
    source = shared_file("c3d/cmu_85_02.c3d")
    summary = run_take(source, tmp_path, load_config(), frames=FRAMES)
    assert _statuses(summary)["simulate"] == "ran"
    root = tmp_path / "cmu_85_02" / "cmu_85_02.usda"
    assert [p.name for p in sublayer_paths(root)][:2] == ["garment.usdc", "body.usdc"]
    assert "penetration" in summary
    stage = Usd.Stage.Open(str(root))
    assert any(p.IsA(UsdGeom.Mesh) and p.GetAttribute("points").GetNumTimeSamples() > 1 for p in stage.Traverse())
