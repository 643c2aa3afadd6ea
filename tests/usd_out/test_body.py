"""The UsdSkel body layer: round trip, USD conventions, skinning parity, incremental writing."""

from __future__ import annotations

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

from pipeline.core.body import SMPL_JOINT_NAMES, SMPL_PARENTS, load_body_model  # noqa: E402
from pipeline.core.body.forward import pose_body  # noqa: E402
from pipeline.core.errors import InputError  # noqa: E402
from pipeline.core.rig.quat import rotvec_to_unitquat, unitquat_to_rotmat  # noqa: E402
from usd_out.body import (  # noqa: E402
    ANIMATION_PATH,
    BODY_ROOT_PATH,
    FITTED_MARKERS_PATH,
    MESH_PATH,
    SKELETON_PATH,
    BodyLayerWriter,
    SolvedBody,
    joint_paths,
    read_body_layer,
    residual_stats,
    write_body_layer,
)
from usd_out.stage import Provenance, read_provenance  # noqa: E402
from usd_out.validate import validate_layer  # noqa: E402

SKIN_TOLERANCE_M = 1e-5
"""UsdSkel's float32 skinning vs the float64 numpy reference."""


@pytest.fixture(scope="module")
def model():
    return load_body_model("default")


def _result(frame_count: int = 12, *, first: int = 7, markers: int = 3, seed: int = 0) -> SolvedBody:
    rng = np.random.default_rng(seed)
    quats = rotvec_to_unitquat(rng.normal(0.0, 0.4, (frame_count, 24, 3)))
    trans = rng.normal(0.0, 0.5, (frame_count, 3))
    residuals = np.abs(rng.normal(0.0, 0.01, (frame_count, markers)))
    residuals[0, 0] = np.nan
    return SolvedBody(
        betas=rng.normal(0.0, 1.0, 10),
        local_rotations=quats,
        translation=trans,
        fps=120.0,
        frame_numbers=np.arange(first, first + frame_count),
        marker_labels=tuple(f"M{i}" for i in range(markers)),
        fitted_markers=rng.normal(0.0, 1.0, (frame_count, markers, 3)),
        residuals=residuals,
    )


def _write(tmp_path, model, result=None, name="body.usdc", **kwargs):
    result = _result() if result is None else result
    prov = Provenance(stage="solve", config={"solve": {"batch_size": 256}}, input_hash="abc")
    return write_body_layer(tmp_path / name, result, prov, model=model, **kwargs), result


def test_round_trip_restores_motion_shape_and_markers(tmp_path, model):
    """Read back what was written: rotations, translation, betas, frames, fitted markers, residuals."""
    path, result = _write(tmp_path, model)
    body = read_body_layer(path)
    assert body.model_spec == "default" and body.gender == "neutral"
    np.testing.assert_allclose(body.betas, result.betas, atol=1e-12)
    np.testing.assert_array_equal(body.frame_numbers, result.frame_numbers)
    assert body.fps == 120.0
    assert body.joint_names == SMPL_JOINT_NAMES
    # Quaternions are stored as float32: compare the rotations, sign-independent.
    dots = np.abs(np.sum(body.local_rotations * result.local_rotations, axis=-1))
    assert np.all(dots > 1.0 - 1e-6)
    np.testing.assert_allclose(body.translation, result.translation, atol=1e-6)
    np.testing.assert_allclose(body.rest_joints, model.rest_joints(result.betas), atol=1e-9)
    assert body.marker_labels == result.marker_labels
    np.testing.assert_allclose(body.fitted_markers, result.fitted_markers, atol=1e-6)
    np.testing.assert_allclose(body.residuals, result.residuals, atol=1e-8, equal_nan=True)
    assert np.isnan(body.residuals[0, 0])
    stats = residual_stats(result.residuals)
    assert body.stats["count"] == stats["count"] == result.residuals.size - 1
    assert body.stats["median"] == pytest.approx(stats["median"], rel=1e-6)
    assert body.stats["p95"] == pytest.approx(stats["p95"], rel=1e-6)
    assert read_provenance(path).input_hash == "abc"


def test_layer_validates_and_carries_stage_metadata(tmp_path, model):
    """Validate with UsdValidation and check upAxis, metersPerUnit, rates, range and defaultPrim."""
    path, result = _write(tmp_path, model)
    assert validate_layer(path) == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 120.0
    assert stage.GetStartTimeCode() == result.frame_numbers[0]
    assert stage.GetEndTimeCode() == result.frame_numbers[-1]
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Take")


def test_skeleton_animation_and_mesh_follow_usdskel(tmp_path, model):
    """Check joints as SMPL paths, world-aligned bind/rest transforms, bindings and skin primvars."""
    path, result = _write(tmp_path, model)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetPrimAtPath(BODY_ROOT_PATH).IsA(UsdSkel.Root)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON_PATH))
    paths = list(skeleton.GetJointsAttr().Get())
    assert paths == joint_paths(SMPL_JOINT_NAMES, SMPL_PARENTS)
    assert paths[4] == "pelvis/left_hip/left_knee"
    rest_joints = model.rest_joints(result.betas)
    bind = skeleton.GetBindTransformsAttr().Get()
    rest = skeleton.GetRestTransformsAttr().Get()
    for j, parent in enumerate(SMPL_PARENTS):
        assert Gf.IsClose(bind[j].ExtractRotationMatrix(), Gf.Matrix3d(1.0), 1e-12)
        np.testing.assert_allclose(bind[j].ExtractTranslation(), rest_joints[j], atol=1e-9)
        offset = rest_joints[j] - (rest_joints[parent] if parent >= 0 else 0.0)
        np.testing.assert_allclose(rest[j].ExtractTranslation(), offset, atol=1e-9)
    binding = UsdSkel.BindingAPI(skeleton.GetPrim())
    assert binding.GetAnimationSourceRel().GetTargets() == [Sdf.Path(ANIMATION_PATH)]
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION_PATH))
    assert list(anim.GetJointsAttr().Get()) == paths
    assert anim.GetRotationsAttr().GetNumTimeSamples() == result.frame_count
    assert anim.GetTranslationsAttr().GetNumTimeSamples() == result.frame_count
    assert anim.GetScalesAttr().GetNumTimeSamples() == 0
    assert all(s == Gf.Vec3h(1, 1, 1) for s in anim.GetScalesAttr().Get())

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH_PATH))
    points = np.asarray(mesh.GetPointsAttr().Get())
    np.testing.assert_allclose(points, model.shaped_vertices(result.betas), atol=1e-6)  # shape baked in
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == model.faces.shape[0]
    mesh_binding = UsdSkel.BindingAPI(mesh.GetPrim())
    assert mesh_binding.GetSkeletonRel().GetTargets() == [Sdf.Path(SKELETON_PATH)]
    indices = mesh_binding.GetJointIndicesPrimvar()
    weights = mesh_binding.GetJointWeightsPrimvar()
    max_nonzero = int((model.weights > 0).sum(axis=1).max())
    k = min(8, max_nonzero)
    assert indices.GetElementSize() == weights.GetElementSize() == k
    assert indices.GetInterpolation() == UsdGeom.Tokens.vertex
    w = np.asarray(weights.Get()).reshape(-1, k)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5)
    assert mesh_binding.GetGeomBindTransformAttr().Get() == Gf.Matrix4d(1.0)
    customs = stage.GetPrimAtPath(BODY_ROOT_PATH).GetCustomData()["body"]
    assert list(customs["betas"]) == pytest.approx(list(result.betas))
    assert customs["jointInfluences"] == k


def test_quaternions_cross_the_usd_boundary_as_wxyz(tmp_path, model):
    """Compare the stored rotations with Gf.Quatf(w, x, y, z) built from our xyzw quaternions."""
    path, result = _write(tmp_path, model)
    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION_PATH))
    frame = int(result.frame_numbers[3])
    stored = anim.GetRotationsAttr().Get(frame)
    for j in (0, 5, 23):
        x, y, z, w = result.local_rotations[3, j]
        expected = Gf.Quatf(float(w), float(x), float(y), float(z))
        got = stored[j]
        assert abs(got.GetReal() - expected.GetReal()) < 1e-6
        np.testing.assert_allclose(got.GetImaginary(), expected.GetImaginary(), atol=1e-6)


def test_usdskel_skinning_matches_pose_body(tmp_path, model):
    """Skin the layer with UsdSkel's own skinning and compare with pipeline.core.body.forward.pose_body."""
    path, result = _write(tmp_path, model)
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(BODY_ROOT_PATH))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    (binding,) = cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies())
    skel_query = cache.GetSkelQuery(binding.GetSkeleton())
    (skinning,) = binding.GetSkinningTargets()
    rest_points = stage.GetPrimAtPath(MESH_PATH).GetAttribute("points").Get()
    frames = [0, 5, result.frame_count - 1]
    expected, _ = pose_body(model, result.betas, unitquat_to_rotmat(result.local_rotations[frames]), result.translation[frames])
    for k, i in enumerate(frames):
        time = float(result.frame_numbers[i])
        points = Vt.Vec3fArray(rest_points)
        assert skinning.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), points, time)
        assert np.abs(np.asarray(points) - expected[k]).max() < SKIN_TOLERANCE_M


def test_chunked_writer_equals_one_call(tmp_path, model):
    """Append a take in uneven chunks and compare the result with the one-call writer."""
    result = _result(frame_count=41, seed=3)
    one, _ = _write(tmp_path, model, result, name="one.usdc")
    chunked, _ = _write(tmp_path, model, result, name="chunked.usdc", chunk_frames=7)
    a, b = read_body_layer(one), read_body_layer(chunked)
    np.testing.assert_array_equal(a.local_rotations, b.local_rotations)
    np.testing.assert_array_equal(a.translation, b.translation)
    np.testing.assert_array_equal(a.fitted_markers, b.fitted_markers)
    assert a.stats == b.stats


def test_writer_without_markers_and_with_fewer_influences(tmp_path, model):
    """Write a body without fitted markers and with 4 influences: no Points prim, elementSize 4."""
    full = _result()
    result = SolvedBody(betas=full.betas, local_rotations=full.local_rotations, translation=full.translation,
                         fps=full.fps, frame_numbers=full.frame_numbers)
    path, _ = _write(tmp_path, model, result, joint_influences=4)
    assert validate_layer(path) == []
    stage = Usd.Stage.Open(str(path))
    assert not stage.GetPrimAtPath(FITTED_MARKERS_PATH)
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH_PATH))
    assert binding.GetJointIndicesPrimvar().GetElementSize() == 4
    body = read_body_layer(path)
    assert body.fitted_markers is None and body.stats == {}


def test_failed_write_leaves_nothing_and_keeps_the_old_layer(tmp_path, model):
    """Raise inside the writer: no new file, no temporary, the earlier layer unchanged."""
    path, _ = _write(tmp_path, model)
    before = path.read_bytes()
    result = _result(seed=9)
    with pytest.raises(RuntimeError, match="boom"):
        with BodyLayerWriter(path, model, result.betas, Provenance(stage="solve"), fps=120.0,
                             first_frame=1, last_frame=12) as writer:
            writer.append(result.local_rotations[:4], result.translation[:4], np.arange(1, 5))
            raise RuntimeError("boom")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["body.usdc"]

    def refuse(stage):
        raise ValueError("invalid")

    with pytest.raises(ValueError, match="invalid"):
        _write(tmp_path, model, result, check=refuse)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["body.usdc"]


def test_writer_rejects_bad_chunks(tmp_path, model):
    """Refuse decreasing frames, NaN rotations and missing fitted markers, naming the problem."""
    result = _result()
    prov = Provenance(stage="solve")
    with pytest.raises(ValueError, match="increase"):
        with BodyLayerWriter(tmp_path / "a.usdc", model, result.betas, prov, fps=120, first_frame=1, last_frame=9) as w:
            w.append(result.local_rotations[:3], result.translation[:3], np.array([5, 6, 7]))
            w.append(result.local_rotations[:3], result.translation[:3], np.array([7, 8, 9]))
    bad = result.local_rotations[:2].copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        with BodyLayerWriter(tmp_path / "b.usdc", model, result.betas, prov, fps=120, first_frame=1, last_frame=2) as w:
            w.append(bad, result.translation[:2], np.array([1, 2]))
    with pytest.raises(ValueError, match="fitted_markers"):
        with BodyLayerWriter(tmp_path / "c.usdc", model, result.betas, prov, fps=120, first_frame=1, last_frame=2,
                             marker_labels=("A",)) as w:
            w.append(result.local_rotations[:2], result.translation[:2], np.array([1, 2]))
    assert list(tmp_path.iterdir()) == []


def test_reader_rejects_missing_and_foreign_files(tmp_path):
    """Give one-line InputErrors for a missing file and for a layer that is not a body layer."""
    with pytest.raises(InputError, match="no body layer"):
        read_body_layer(tmp_path / "nothing.usdc")
    other = tmp_path / "other.usda"
    stage = Usd.Stage.CreateNew(str(other))
    UsdGeom.Xform.Define(stage, "/Take")
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="not a body layer"):
        read_body_layer(other)
    junk = tmp_path / "junk.usdc"
    junk.write_bytes(b"not usd at all")
    with pytest.raises(InputError):
        read_body_layer(junk)


def test_long_take_round_trip(tmp_path, model):
    """Write and read a take as long as cmu_135_02 (5202 frames) in chunks."""
    frame_count = 5202
    rng = np.random.default_rng(1)
    result = SolvedBody(
        betas=np.zeros(10),
        local_rotations=rotvec_to_unitquat(rng.normal(0.0, 0.2, (frame_count, 24, 3))),
        translation=np.cumsum(rng.normal(0.0, 0.001, (frame_count, 3)), axis=0),
        fps=120.0,
        frame_numbers=np.arange(1, frame_count + 1),
        marker_labels=tuple(f"M{i}" for i in range(41)),
        fitted_markers=rng.normal(0.0, 1.0, (frame_count, 41, 3)),
        residuals=np.abs(rng.normal(0.0, 0.01, (frame_count, 41))),
    )
    path, _ = _write(tmp_path, model, result)
    body = read_body_layer(path)
    assert body.frame_count == frame_count
    np.testing.assert_allclose(body.translation[-1], result.translation[-1], atol=1e-6)
    assert validate_layer(path) == []
