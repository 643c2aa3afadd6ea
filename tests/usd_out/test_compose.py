"""The take's root layer: sublayers strongest first with relative paths, metadata, retiming."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: E402

from pipeline.core.body import load_body_model  # noqa: E402
from pipeline.core.rig.quat import rotvec_to_unitquat  # noqa: E402
from usd_out.body import SolvedBody, write_body_layer  # noqa: E402
from usd_out.compose import compose_take, layer_timing, sublayer_paths  # noqa: E402
from usd_out.stage import Provenance, read_provenance, write_layer_stage  # noqa: E402
from usd_out.validate import validate_layer  # noqa: E402

FRAMES = np.arange(11, 11 + 48)  # 48 frames at 120 Hz starting at frame 11


def _body_layer(path):
    rng = np.random.default_rng(0)
    result = SolvedBody(
        betas=np.zeros(10),
        local_rotations=rotvec_to_unitquat(rng.normal(0.0, 0.2, (FRAMES.size, 24, 3))),
        translation=np.zeros((FRAMES.size, 3)),
        fps=120.0,
        frame_numbers=FRAMES,
    )
    return write_body_layer(path, result, Provenance(stage="solve"), model=load_body_model("default"))


def _points_layer(path, prim_path, *, fps, times, offset_per_time=0.0):
    """A small layer with a time-sampled mesh (a garment stand-in) or points."""
    with write_layer_stage(path, Provenance(stage="simulate"), time_codes_per_second=fps,
                           start_time_code=times[0], end_time_code=times[-1]) as stage:
        mesh = UsdGeom.Mesh.Define(stage, prim_path)
        base = np.array([[0, 1, 0], [0.1, 1, 0], [0, 1.1, 0]], dtype=np.float32)
        mesh.CreateFaceVertexCountsAttr([3])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.array([[0, 1, 0], [2, 1.1, 0]], dtype=np.float32)))
        attr = mesh.CreatePointsAttr()
        for t in times:
            attr.Set(Vt.Vec3fArray.FromNumpy(base + np.float32([t * offset_per_time, 0, 0])), float(t))
    return path


@pytest.fixture
def take_dir(tmp_path):
    directory = tmp_path / "take_a"
    directory.mkdir()
    _body_layer(directory / "body.usdc")
    _points_layer(directory / "markers.usdc", "/Take/Markers", fps=120.0, times=[float(f) for f in FRAMES])
    return directory


def test_root_layer_sublayers_strongest_first_with_relative_paths(take_dir):
    """Compose body over markers: relative paths in the given order, metadata from the take."""
    root = compose_take(take_dir / "take_a.usda", [take_dir / "body.usdc", take_dir / "markers.usdc"],
                        take_name="take_a", source="/data/take_a.c3d")
    layer = Sdf.Layer.OpenAsAnonymous(str(root))
    assert list(layer.subLayerPaths) == ["./body.usdc", "./markers.usdc"]
    assert layer.timeCodesPerSecond == 120.0
    assert (layer.startTimeCode, layer.endTimeCode) == (FRAMES[0], FRAMES[-1])
    assert layer.defaultPrim == "Take"
    text = root.read_text()
    assert text.startswith("#usda") and 'upAxis = "Y"' in text and "metersPerUnit = 1" in text
    # The root layer holds metadata only; the prims come from the sublayers.
    assert not layer.rootPrims
    assert read_provenance(root).stage == "compose"
    assert sublayer_paths(root) == [(take_dir / "body.usdc").resolve(), (take_dir / "markers.usdc").resolve()]


def test_composed_stage_opens_and_every_layer_validates(take_dir):
    """Open the composed stage with Usd.Stage.Open and validate the root and each sublayer."""
    root = compose_take(take_dir / "take_a.usda", [take_dir / "body.usdc", take_dir / "markers.usdc"])
    stage = Usd.Stage.Open(str(root))
    assert stage.GetPrimAtPath("/Take/Body/Skeleton") and stage.GetPrimAtPath("/Take/Markers")
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Take")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    for path in (root, *sublayer_paths(root)):
        assert validate_layer(path) == [], path


def test_moved_take_folder_still_composes(take_dir, tmp_path):
    """Copy the take folder elsewhere: the relative sublayers resolve in the copy."""
    compose_take(take_dir / "take_a.usda", [take_dir / "body.usdc", take_dir / "markers.usdc"])
    moved = tmp_path / "elsewhere" / "take_a"
    shutil.copytree(take_dir, moved)
    shutil.rmtree(take_dir)
    stage = Usd.Stage.Open(str(moved / "take_a.usda"))
    assert stage.GetPrimAtPath("/Take/Body/Mesh")
    assert stage.GetRootLayer().subLayerPaths[0] == "./body.usdc"


def test_garment_at_another_rate_is_retimed_by_usd(take_dir):
    """Sublayer a 30 Hz layer under a 120 Hz root: its samples land at the same seconds."""
    # Garment time codes are seconds x 30; the take's frame f is at f / 120 s.
    times = [float(t) for t in range(3, 15)]
    _points_layer(take_dir / "garment.usdc", "/Take/Garment", fps=30.0, times=times, offset_per_time=0.01)
    root = compose_take(take_dir / "take_a.usda",
                        [take_dir / "garment.usdc", take_dir / "body.usdc", take_dir / "markers.usdc"])
    stage = Usd.Stage.Open(str(root))
    assert layer_timing(root)[0] == 120.0
    points = stage.GetPrimAtPath("/Take/Garment").GetAttribute("points")
    # Garment time 10 (1/3 s) is the take's frame 40 at 120 Hz.
    assert np.asarray(points.Get(40.0))[0, 0] == pytest.approx(0.10, abs=1e-6)
    assert np.asarray(points.Get(20.0))[0, 0] == pytest.approx(0.05, abs=1e-6)
    assert validate_layer(root) == []


def test_failed_check_keeps_the_previous_root_layer(take_dir):
    """Raise in the check: the earlier root layer stays byte for byte, no temporary is left."""
    root = compose_take(take_dir / "take_a.usda", [take_dir / "markers.usdc"])
    before = root.read_bytes()

    def refuse(stage):
        raise RuntimeError("not valid")

    with pytest.raises(RuntimeError):
        compose_take(root, [take_dir / "body.usdc", take_dir / "markers.usdc"], check=refuse)
    assert root.read_bytes() == before
    assert sorted(p.name for p in take_dir.iterdir()) == ["body.usdc", "markers.usdc", "take_a.usda"]


def test_missing_sublayer_is_refused(take_dir):
    """Refuse to compose a sublayer that does not exist (nothing written)."""
    with pytest.raises(FileNotFoundError, match="garment.usdc"):
        compose_take(take_dir / "take_a.usda", [take_dir / "garment.usdc", take_dir / "body.usdc"])
    assert not (take_dir / "take_a.usda").exists()
