"""The garment layer written and read back, garment layers authored elsewhere, and a user's USD mesh."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from pipeline.core.config import SimulateConfig
from pipeline.core.errors import InputError
from usd_out.garment import GARMENT_PRIM_PATH, read_garment_layer, read_garment_points, write_garment_layer
from usd_out.mesh import fan_triangulate, read_usd_mesh
from usd_out.validate import validate_layer


def _animation(frames: int = 3):
    """A two-triangle square moving up 1 cm per frame, shaped like the simulate stage's SimulatedGarment."""
    rest = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    points = np.stack([rest + [0.0, 0.01 * k, 0.0] for k in range(frames)]).astype(np.float32)
    garment = SimpleNamespace(name="square", source="test", faces=np.array([[0, 1, 2], [0, 2, 3]]), vertex_count=4)
    return SimpleNamespace(garment=garment, points=points, fps=20.0, frame_count=frames, times=np.arange(frames) / 20.0)


def test_written_layer_reads_back(tmp_path):
    """Write a garment layer and read its points, faces, time codes, rate and customData back."""
    animation = _animation()
    path = write_garment_layer(tmp_path / "garment.usdc", animation, SimulateConfig(), start_time_code=4.0)
    assert validate_layer(path) == []
    layer = read_garment_layer(path)
    assert layer.name == "Garment" and layer.fps == 20.0
    np.testing.assert_array_equal(layer.time_codes, [4.0, 5.0, 6.0])
    np.testing.assert_allclose(layer.times, [0.2, 0.25, 0.3])
    np.testing.assert_allclose(layer.points, animation.points, atol=1e-7)
    assert layer.points.dtype == np.float32
    np.testing.assert_array_equal(layer.faces, animation.garment.faces)
    assert layer.custom_data["vertexCount"] == 4 and "areal_density" in layer.custom_data["material"]
    points, faces, fps = read_garment_points(path)
    assert points.shape == (3, 4, 3) and faces.shape == (2, 3) and fps == 20.0


def test_layer_authored_elsewhere_is_scaled_and_triangulated(tmp_path):
    """Take the first time-sampled Mesh of a centimetre layer with a quad: metres, two triangles."""
    path = tmp_path / "other.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetTimeCodesPerSecond(10)
    UsdGeom.Mesh.Define(stage, "/World/Static").CreatePointsAttr([(0, 0, 0)] * 3)  # no samples: skipped
    mesh = UsdGeom.Mesh.Define(stage, "/World/Cloth")
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    for t in (0, 5):
        mesh.CreatePointsAttr().Set([Gf.Vec3f(0, t, 0), Gf.Vec3f(100, t, 0), Gf.Vec3f(100, 100 + t, 0), Gf.Vec3f(0, 100 + t, 0)], t)
    stage.Save()
    layer = read_garment_layer(path)
    assert layer.name == "Cloth" and GARMENT_PRIM_PATH != "/World/Cloth"
    np.testing.assert_array_equal(layer.faces, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(layer.times, [0.0, 0.5])
    np.testing.assert_allclose(layer.points[1, 2], [1.0, 1.05, 0.0], atol=1e-6)


def test_unreadable_garment_layers_are_input_errors(tmp_path):
    """Refuse a damaged file and a layer without animated mesh with one line naming the file."""
    bad = tmp_path / "garment.usdc"
    bad.write_bytes(b"PXR-USDC this is not a crate file")
    with pytest.raises(InputError, match="garment.usdc: not a USD layer"):
        read_garment_layer(bad)
    empty = tmp_path / "empty.usda"
    Usd.Stage.CreateNew(str(empty)).Save()
    with pytest.raises(InputError, match="no mesh with time-sampled points"):
        read_garment_layer(empty)


def test_user_mesh_is_baked_to_world_y_up_in_file_units(tmp_path):
    """Read a Z-up mesh under a translated Xform: transform applied, Y-up, units reported not applied."""
    path = tmp_path / "shirt.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.Xform.Define(stage, "/G").AddTranslateOp().Set(Gf.Vec3d(0, 0, 50))
    mesh = UsdGeom.Mesh.Define(stage, "/G/Shirt")
    mesh.CreatePointsAttr([(0, 0, 0), (10, 0, 0), (10, 10, 0), (0, 10, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.Save()
    vertices, faces, unit = read_usd_mesh(path)
    assert unit == 0.01 and faces.shape == (2, 3)
    np.testing.assert_allclose(vertices[2], [10.0, 50.0, -10.0])  # (x, y, z) Z-up -> (x, z, -y)


def test_fan_triangulate():
    """Fan polygons around their first vertex; skip polygons under three vertices."""
    faces = fan_triangulate(np.array([3, 4, 2]), np.array([0, 1, 2, 3, 4, 5, 6, 7, 8]))
    np.testing.assert_array_equal(faces, [[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    assert fan_triangulate(np.array([], np.int64), np.array([], np.int64)).shape == (0, 3)
