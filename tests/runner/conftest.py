"""Fixtures for the runner tests: a small demo take and stand-in stages.

The stand-in `solve` follows the stage contract exactly as the real one must (reads
markers.usdc, writes body.usdc through `usd_out.body.write_body_layer` with its provenance), but
fits nothing: the body stands at the markers' centroid. It lets the runner's chaining, skipping
and failure handling be tested whether or not the real solve stage is installed.
"""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest

from pipeline.app import stages as registry
from pipeline.core.stage import StageDef


@pytest.fixture(scope="session")
def demo_c3d(tmp_path_factory) -> Path:
    """The built-in demo walk, 1 s at 60 Hz, as a C3D (shared by the tests, read-only)."""
    from pipeline.app.demo import write_demo_take

    return write_demo_take(tmp_path_factory.mktemp("demo_take"), fps=60.0, seconds=1.0)


def _solve_provenance(take, config):
    from usd_out.stage import Provenance, file_hash

    return Provenance.for_config("solve", {"solve": config.solve, "body": config.body, "output": config.output},
                                 file_hash(take.layer("markers")))


def make_fake_solve(*, fail_after: int | None = None) -> types.SimpleNamespace:
    """A stand-in solve stage; `fail_after=N` raises after appending N frames to its writer."""
    module = types.SimpleNamespace(calls=[])

    def run(take, config, progress):
        from pipeline.core.body import load_body_model
        from usd_out.body import BodyLayerWriter
        from usd_out.markers import read_markers_layer

        module.calls.append(take.name)
        markers = read_markers_layer(take.layer("markers"))
        model = load_body_model(config.body.model)
        betas = np.zeros(model.shape_count)
        valid = markers.valid[..., None]
        centroid = (markers.positions * valid).sum(axis=1) / np.maximum(valid.sum(axis=1), 1)
        trans = centroid - model.rest_joints(betas)[0]
        # Not a fit: some motion of every joint, so the exports have rotations to carry.
        from pipeline.core.rig.quat import rotvec_to_unitquat

        phase = 0.1 * markers.frame_numbers[:, None, None] + np.arange(model.joint_count)[None, :, None]
        quats = rotvec_to_unitquat(0.3 * np.sin(phase + np.array([0.0, 2.0, 4.0])))
        fitted = np.repeat(centroid[:, None, :], markers.marker_count, axis=1)
        residuals = np.where(markers.valid, np.linalg.norm(markers.positions - fitted, axis=-1), np.nan)
        with BodyLayerWriter(take.layer("body"), model, betas, _solve_provenance(take, config), fps=markers.fps,
                             first_frame=int(markers.frame_numbers[0]), last_frame=int(markers.frame_numbers[-1]),
                             marker_labels=markers.labels,
                             joint_influences=config.output.joint_influences) as writer:
            for start in range(0, markers.frame_count, 16):
                if fail_after is not None and start >= fail_after:
                    raise RuntimeError("the stand-in solve failed on purpose")
                sl = slice(start, start + 16)
                writer.append(quats[sl], trans[sl], markers.frame_numbers[sl], fitted_markers=fitted[sl],
                              residuals=residuals[sl])
        take.write_metrics("solve", {"frames": markers.frame_count})
        return [take.layer("body")]

    module.run = run
    module.stage = StageDef(
        name="solve", needs=("ingest",), layers=lambda take, config: [take.layer("body")],
        provenance=_solve_provenance,
        run=lambda take, config, progress: module.run(take, config, progress),  # tests swap module.run
        summary=_solve_summary,
    )
    return module


def _solve_summary(take, config):
    from stages.solve.stage import summary

    return summary(take, config)


def make_fake_simulate() -> types.SimpleNamespace:
    """A stand-in simulate stage (the real one's option check, a tiny garment written)."""
    from stages.simulate.stage import check, enabled, layers, summary

    module = types.SimpleNamespace(calls=[])

    def provenance_for(take, config):
        from usd_out.stage import Provenance, file_hash

        return Provenance.for_config("simulate", {"simulate": config.simulate}, file_hash(take.layer("body")))

    def run(take, config, progress):
        from pxr import UsdGeom, Vt

        from usd_out.body import read_body_layer
        from usd_out.stage import write_layer_stage

        module.calls.append(take.name)
        body = read_body_layer(take.layer("body"), markers=False)
        rate = config.simulate.output_fps
        seconds = body.frame_numbers / body.fps
        times = np.unique(np.round(seconds * rate))
        with write_layer_stage(take.layer("garment"), provenance_for(take, config), time_codes_per_second=rate,
                               start_time_code=float(times[0]), end_time_code=float(times[-1])) as stage:
            mesh = UsdGeom.Mesh.Define(stage, "/Take/Garment")
            mesh.CreateFaceVertexCountsAttr([3])
            mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
            base = np.array([[0, 1, 0], [0.1, 1, 0], [0, 1.1, 0]], dtype=np.float32)
            mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.array([[-5, 0, -5], [5, 2, 5]], dtype=np.float32)))
            points = mesh.CreatePointsAttr()
            for t in times:
                points.Set(Vt.Vec3fArray.FromNumpy(base + np.float32([0, 0, t * 0.01])), float(t))
        take.write_metrics("simulate", {"penetration_share_peak": 0.0012, "penetration_share": [0.0012, 0.0]})
        return [take.layer("garment")]

    module.run = run
    module.stage = StageDef(
        name="simulate", needs=("solve",), layers=layers, provenance=provenance_for,
        run=lambda take, config, progress: module.run(take, config, progress),
        enabled=enabled, check=check, summary=summary,
    )
    return module


@pytest.fixture
def fake_stages(monkeypatch):
    """Put the stand-in solve and simulate in the stage list the runner chains; return them."""
    solve = make_fake_solve()
    simulate = make_fake_simulate()
    monkeypatch.setattr(registry, "STAGES", (registry.INGEST, solve.stage, simulate.stage, registry.RETARGET))
    return types.SimpleNamespace(solve=solve, simulate=simulate)


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.rglob("*") if ".tmp" in p.name or p.name.startswith(".write-check"))


@pytest.fixture
def leftovers():
    """A function listing the temporary files writers left in a folder (there must be none)."""
    return _leftovers
