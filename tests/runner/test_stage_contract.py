"""A fifth stage through `StageDef` alone: the runner runs it, skips it when up to date, switches
it off, composes its layer and merges its summary, with no change to the runner."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pxr")

from pipeline.app import stages as registry  # noqa: E402
from pipeline.app.runner import run_take  # noqa: E402
from pipeline.core.config import load_config  # noqa: E402
from pipeline.core.stage import StageDef  # noqa: E402
from usd_out.compose import sublayer_paths  # noqa: E402
from usd_out.validate import validate_layer  # noqa: E402


def _toy_stage(calls: list[str], *, on: dict) -> StageDef:
    """Marks the body's lowest point per frame as a `/Take/Floor` Points prim in `floor.usdc`."""

    def layers(take, config):
        return [take.layer("floor")]

    def provenance(take, config):
        from usd_out.stage import Provenance, file_hash

        body = take.layer("body")
        return Provenance(stage="floor", input_hash=file_hash(body)) if body.is_file() else None

    def run(take, config, progress):
        from pxr import UsdGeom, Vt

        from usd_out.body import read_body_layer
        from usd_out.stage import write_layer_stage

        calls.append(take.name)
        body = read_body_layer(take.layer("body"), markers=False)
        lowest = body.translation.copy()
        lowest[:, 1] = 0.0
        frames = body.frame_numbers.astype(float)
        with write_layer_stage(take.layer("floor"), provenance(take, config), time_codes_per_second=body.fps,
                               start_time_code=frames[0], end_time_code=frames[-1]) as stage:
            points = UsdGeom.Points.Define(stage, "/Take/Floor")
            points.CreateWidthsAttr(Vt.FloatArray([0.02]))
            attr = points.CreatePointsAttr()
            for i, frame in enumerate(frames):
                attr.Set(Vt.Vec3fArray.FromNumpy(lowest[i : i + 1].astype(np.float32)), frame)
            progress(1, 1)
        take.write_metrics("floor", {"frames": len(frames)})
        return [take.layer("floor")]

    def summary(take, config):
        return {"floor_frames": take.read_metrics()["floor"]["frames"]}

    return StageDef(name="floor", needs=("solve",), layers=layers, provenance=provenance, run=run,
                    enabled=lambda config: on["value"], summary=summary)


def test_a_fifth_stage_runs_skips_switches_off_and_composes(fake_stages, demo_c3d, tmp_path, monkeypatch):
    calls: list[str] = []
    on = {"value": True}
    monkeypatch.setattr(registry, "STAGES", registry.STAGES + (_toy_stage(calls, on=on),))
    config = load_config()

    summary = run_take(demo_c3d, tmp_path, config, garment="none")
    statuses = {n: st["status"] for n, st in summary["stages"].items()}
    assert statuses == {"ingest": "ran", "solve": "ran", "simulate": "off", "retarget": "off", "floor": "ran"}
    assert summary["floor_frames"] == summary["frames"] == 60
    root = summary["root_layer"]
    assert [p.name for p in sublayer_paths(root)] == ["floor.usdc", "body.usdc", "markers.usdc"]
    assert validate_layer(root) == []

    again = run_take(demo_c3d, tmp_path, config, garment="none")
    assert again["stages"]["floor"]["status"] == "up to date" and calls == ["demo_walk"]

    forced = run_take(demo_c3d, tmp_path, config, garment="none", only="floor", force=True)
    assert {n: st["status"] for n, st in forced["stages"].items()} == {
        "ingest": "kept", "solve": "kept", "simulate": "off", "retarget": "off", "floor": "ran"}
    assert len(calls) == 2

    on["value"] = False
    off = run_take(demo_c3d, tmp_path, config, garment="none")
    assert off["stages"]["floor"]["status"] == "off" and "floor_frames" not in off
    assert [p.name for p in sublayer_paths(off["root_layer"])] == ["body.usdc", "markers.usdc"]
