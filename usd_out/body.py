"""The body layer: the solved body as UsdSkel (skeleton, animation, skinned mesh), written and read.

Layout (`/Take` is the defaultPrim; time code = the take's frame number, timeCodesPerSecond = fps):

    /Take/Body                  SkelRoot
        body:model              string     uniform: body model spec ("default" or a model file path)
        body:gender             string     uniform: neutral | male | female
        body:betas              double[]   uniform: shape coefficients, (shape_count,)
        body:frameNumbers       int64[]    uniform: the frames, (frame_count,)
        body:fps                double     uniform: frame rate [Hz]
        customData              {"body": {model, gender, betas, jointInfluences, residual stats}}
    /Take/Body/Skeleton         Skeleton, SkelBindingAPI (skel:animationSource -> Animation)
        joints                  token[]    SMPL joint names as paths ("pelvis", "pelvis/left_hip", ...)
        bindTransforms          matrix4d[] world rest transform of each joint: translate(J_j)
        restTransforms          matrix4d[] local rest transform: translate(J_j - J_parent)
    /Take/Body/Animation        SkelAnimation
        rotations               quatf[]    time-sampled local rotations (SMPL's: relative to the
                                           parent, in the world-aligned rest frame)
        translations            float3[]   time-sampled: the rest offsets, the root's = J_0 + trans
        scales                  half3[]    constant ones
    /Take/Body/Mesh             Mesh, SkelBindingAPI (skel:skeleton -> Skeleton)
        points                  the take's shaped rest mesh (betas baked in) [m]
        primvars:skel:jointIndices / jointWeights   vertex, elementSize K (the top K influences)
        primvars:skel:geomBindTransform             identity
    /Take/FittedMarkers         Points (optional): the solved marker positions on the body,
        points                  time-sampled (marker_count,) [m]
        primvars:markers:residual   float[] time-sampled, vertex: distance of each observed marker
                                    to its fitted position [m], NaN where it was not observed
        markers:labels          string[]   uniform

The rest joint frames are world-aligned (the SMPL convention), so every bind transform is a pure
translation and UsdSkel's skinning `skel_j * inverse(bind_j)` is exactly SMPL's `G_j [I | -J_j]`.
Quaternions are xyzw everywhere in the project; `Gf.Quatf` is (w, x, y, z) in its constructor but
stores (x, y, z, w) in memory, so `Vt.QuatfArray.FromNumpy(xyzw)` is the reorder at this boundary
(a test checks it against `Gf.Quatf(w, x, y, z)`). SMPL pose correctives (posedirs) are not
representable in plain UsdSkel and are not written (the default body has none).

Writing is incremental: `BodyLayerWriter.append` takes chunks of frames, so a stage can solve and
write a long take without holding a second copy of it; `write_body_layer` is the one-call form.
"""

from __future__ import annotations

import dataclasses

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

try:
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline.core.body import SMPL_JOINT_NAMES, SMPL_PARENTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, BodyModel, load_body_model
from pipeline.core.errors import InputError

from .stage import Provenance, _to_vt, open_layer_stage, plain_data, write_layer_stage

__all__ = [
    "BODY_ROOT_PATH",
    "SKELETON_PATH",
    "ANIMATION_PATH",
    "MESH_PATH",
    "FITTED_MARKERS_PATH",
    "DEFAULT_JOINT_INFLUENCES",
    "SolvedBody",
    "BodyLayer",
    "BodyLayerWriter",
    "write_body_layer",
    "read_body_layer",
    "joint_paths",
    "residual_stats",
]

BODY_ROOT_PATH = "/Take/Body"
SKELETON_PATH = "/Take/Body/Skeleton"
ANIMATION_PATH = "/Take/Body/Animation"
MESH_PATH = "/Take/Body/Mesh"
FITTED_MARKERS_PATH = "/Take/FittedMarkers"
DEFAULT_JOINT_INFLUENCES = 8
"""Most joint influences per vertex written (fewer when no vertex has that many: lossless then)."""

_RESIDUAL = "markers:residual"
_CHUNK_FRAMES = 512


@dataclass(frozen=True, eq=False)
class SolvedBody:
    """What the solve stage hands to `write_body_layer`.

    Attributes:
        betas: shape coefficients, shape (shape_count,).
        local_rotations: xyzw unit quaternions of each joint relative to its parent in the
            world-aligned rest frame (SMPL's convention), shape (frame_count, joint_count, 4).
        translation: SMPL's `trans` [m], shape (frame_count, 3): added to every posed vertex and
            joint, so the root joint sits at `rest_joints(betas)[0] + translation`.
        fps: frame rate [Hz].
        frame_numbers: the recording's frame numbers (the time codes), int64, (frame_count,).
        marker_labels: labels of the fitted markers, (marker_count,); () when none are given.
        fitted_markers: marker positions on the solved body [m], (frame_count, marker_count, 3).
        residuals: distance from each observed marker to its fitted position [m], NaN where the
            marker was not observed, (frame_count, marker_count).
    """

    betas: np.ndarray
    local_rotations: np.ndarray
    translation: np.ndarray
    fps: float
    frame_numbers: np.ndarray
    marker_labels: tuple[str, ...] = ()
    fitted_markers: np.ndarray | None = None
    residuals: np.ndarray | None = None

    def __post_init__(self) -> None:
        rot = np.asarray(self.local_rotations, dtype=np.float64)
        frame_count = rot.shape[0] if rot.ndim == 3 else -1
        if rot.ndim != 3 or rot.shape[2] != 4:
            raise ValueError(f"local_rotations must be (F, J, 4), got {rot.shape}")
        trans = np.asarray(self.translation, dtype=np.float64)
        frames = np.asarray(self.frame_numbers, dtype=np.int64)
        if trans.shape != (frame_count, 3) or frames.shape != (frame_count,):
            raise ValueError(f"translation {trans.shape} / frame_numbers {frames.shape} do not match {frame_count} frames")
        object.__setattr__(self, "betas", np.asarray(self.betas, dtype=np.float64).reshape(-1))
        object.__setattr__(self, "local_rotations", rot)
        object.__setattr__(self, "translation", trans)
        object.__setattr__(self, "frame_numbers", frames)
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "marker_labels", tuple(str(s) for s in self.marker_labels))
        marker_count = len(self.marker_labels)
        if self.fitted_markers is not None:
            fitted = np.asarray(self.fitted_markers, dtype=np.float64)
            if fitted.shape != (frame_count, marker_count, 3):
                raise ValueError(f"fitted_markers must be {(frame_count, marker_count, 3)}, got {fitted.shape}")
            object.__setattr__(self, "fitted_markers", fitted)
        if self.residuals is not None:
            res = np.asarray(self.residuals, dtype=np.float64)
            if res.shape != (frame_count, marker_count):
                raise ValueError(f"residuals must be {(frame_count, marker_count)}, got {res.shape}")
            object.__setattr__(self, "residuals", res)

    @property
    def frame_count(self) -> int:
        return int(self.local_rotations.shape[0])

    @property
    def joint_count(self) -> int:
        return int(self.local_rotations.shape[1])


@dataclass(frozen=True, eq=False)
class BodyLayer:
    """A body layer read back (`read_body_layer`): the body model spec and the motion on it.

    Attributes:
        path: the layer file.
        model_spec: body model spec ("default" or a model file path) for `load_body_model`.
        gender: neutral | male | female.
        betas: shape coefficients (shape_count,).
        local_rotations: (frame_count, joint_count, 4) xyzw, float64.
        translation: (frame_count, 3) SMPL `trans` [m].
        fps: frame rate [Hz].
        frame_numbers: (frame_count,) int64, the time codes.
        joint_names: (joint_count,) joint names (SMPL's).
        rest_joints: (joint_count, 3) the shaped rest joints of the take [m].
        marker_labels: fitted marker labels, () when the layer has none.
        fitted_markers: (frame_count, marker_count, 3) [m] or None.
        residuals: (frame_count, marker_count) [m], NaN where not observed, or None.
        stats: the residual statistics stored in the layer (median, p95, ... [m]).
        excluded_markers: the labels the solve left out as bad (its `excludedMarkers` note).
    """

    path: Path
    model_spec: str
    gender: str
    betas: np.ndarray
    local_rotations: np.ndarray
    translation: np.ndarray
    fps: float
    frame_numbers: np.ndarray
    joint_names: tuple[str, ...]
    rest_joints: np.ndarray
    marker_labels: tuple[str, ...] = ()
    fitted_markers: np.ndarray | None = None
    residuals: np.ndarray | None = None
    stats: Mapping[str, Any] = field(default_factory=dict)
    excluded_markers: tuple[str, ...] = ()

    @property
    def frame_count(self) -> int:
        return int(self.local_rotations.shape[0])

    @property
    def has_hands(self) -> bool:
        """Whether the skeleton is SMPL-H's 52 joints (fingers solved)."""
        return self.joint_names == SMPLH_JOINT_NAMES

    def load_model(self) -> BodyModel:
        """The body model the layer was solved with (cached by the loader)."""
        return load_body_model(self.model_spec, shape_count=int(self.betas.shape[0]), hands=self.has_hands)

    def body_only(self) -> "BodyLayer":
        """The layer on SMPL's 24 joints: a 52-joint layer's body joints with SMPL's hand joints
        unrotated (at the middle finger's base, as `reduce_to_body` puts them); the fingers'
        motion dropped. What the stages that drive the 24-joint body (garment, retargeting,
        exports) read."""
        if not self.has_hands:
            return self
        names = list(SMPLH_JOINT_NAMES)
        hands_rest = self.rest_joints[[names.index("left_middle1"), names.index("right_middle1")]]
        rotations = np.concatenate([self.local_rotations[:, :22], np.tile([0.0, 0.0, 0.0, 1.0], (self.frame_count, 2, 1))], 1)
        return dataclasses.replace(self, local_rotations=rotations, joint_names=SMPL_JOINT_NAMES,
                                   rest_joints=np.concatenate([self.rest_joints[:22], hands_rest]))

    def skeletal_motion(self, name: str = "body"):
        """The motion as a `pipeline.core.rig.motion.SkeletalMotion` on the take's shaped rest skeleton."""
        from pipeline.core.rig.motion import SkeletalMotion

        return SkeletalMotion(
            joint_names=self.joint_names,
            parents=np.asarray(SMPL_PARENTS if self.joint_names == SMPL_JOINT_NAMES else SMPLH_PARENTS if self.has_hands
                               else self.load_model().parents),
            rest_positions=self.rest_joints,
            local_rotations=self.local_rotations,
            root_translation=self.rest_joints[0] + self.translation,
            fps=self.fps,
            name=name,
        )


def joint_paths(joint_names: Sequence[str], parents: Sequence[int]) -> list[str]:
    """UsdSkel joint paths: each joint's name under its parent's path ("pelvis/left_hip")."""
    paths: list[str] = []
    for j, name in enumerate(joint_names):
        p = int(parents[j])
        paths.append(name if p < 0 else f"{paths[p]}/{name}")
    return paths


def residual_stats(residuals: np.ndarray | None) -> dict[str, float | int]:
    """Median, p95, mean and max [m] over the observed (finite) residuals, with their count."""
    if residuals is None:
        return {}
    values = np.asarray(residuals, dtype=np.float64).reshape(-1)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"count": 0}
    return {
        "count": int(values.size),
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "mean": float(values.mean()),
        "max": float(values.max()),
    }


def _translate(t: np.ndarray) -> Gf.Matrix4d:
    m = Gf.Matrix4d(1.0)
    m.SetTranslateOnly(Gf.Vec3d(*(float(x) for x in t)))
    return m


class BodyLayerWriter:
    """Write a body layer frame chunk by frame chunk; save and rename on `close()` / context exit.

    Usage:
        with BodyLayerWriter(path, model, betas, provenance, fps=120, first_frame=1,
                             last_frame=5202, marker_labels=labels) as writer:
            for chunk in chunks:
                writer.append(chunk.rotations, chunk.translation, chunk.frame_numbers,
                              fitted_markers=chunk.fitted, residuals=chunk.residuals)

    Frames must come in increasing order; `last_frame` sets the end time code (it is corrected
    to the last appended frame at the end). On an exception inside the block nothing is written.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        model: BodyModel,
        betas: np.ndarray,
        provenance: Provenance,
        *,
        fps: float,
        first_frame: int,
        last_frame: int,
        model_spec: str = "default",
        gender: str = "neutral",
        marker_labels: Sequence[str] = (),
        joint_influences: int = DEFAULT_JOINT_INFLUENCES,
        custom_data: Mapping[str, Any] | None = None,
        check: Callable[[Usd.Stage], None] | None = None,
    ):
        if tuple(model.joint_names) not in (SMPL_JOINT_NAMES, SMPLH_JOINT_NAMES):
            raise ValueError(f"body model has {model.joint_count} joints; the body layer needs SMPL's 24 or SMPL-H's 52")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.path = Path(path)
        self.model = model
        self.betas = np.asarray(betas, dtype=np.float64).reshape(-1)
        self.provenance = provenance
        self.fps = float(fps)
        self.first_frame = int(first_frame)
        self.last_frame = int(last_frame)
        self.model_spec = str(model_spec)
        self.gender = str(gender)
        self.marker_labels = tuple(str(s) for s in marker_labels)
        self.joint_influences = int(joint_influences)
        self.custom_data = dict(custom_data or {})
        self.check = check
        self._context = None
        self._stage: Usd.Stage | None = None
        self._frames: list[np.ndarray] = []
        self._residuals: list[np.ndarray] = []
        self._last_written: int | None = None

    # -- context protocol

    def __enter__(self) -> "BodyLayerWriter":
        self._context = write_layer_stage(
            self.path,
            self.provenance,
            time_codes_per_second=self.fps,
            start_time_code=float(self.first_frame),
            end_time_code=float(max(self.last_frame, self.first_frame)),
        )
        self._stage = self._context.__enter__()
        self._author_static(self._stage)
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        context, self._context = self._context, None
        try:
            if exc_type is None:
                self._finish(self._stage)
        except BaseException as err:
            context.__exit__(type(err), err, err.__traceback__)
            self._stage = None
            raise
        self._stage = None
        return bool(context.__exit__(exc_type, exc, tb))

    # -- authoring

    def _author_static(self, stage: Usd.Stage) -> None:
        model = self.model
        shaped = model.shaped_vertices(self.betas)
        rest_joints = np.einsum("jv,vc->jc", model.J_regressor, shaped)
        self._rest_joints = rest_joints
        parents = np.asarray(model.parents)
        self._rest_offsets = rest_joints - np.where(parents[:, None] >= 0, rest_joints[np.maximum(parents, 0)], 0.0)

        root = UsdSkel.Root.Define(stage, BODY_ROOT_PATH)
        root_prim = root.GetPrim()
        uniform = Sdf.VariabilityUniform
        root_prim.CreateAttribute("body:model", Sdf.ValueTypeNames.String, custom=True, variability=uniform).Set(self.model_spec)
        root_prim.CreateAttribute("body:gender", Sdf.ValueTypeNames.String, custom=True, variability=uniform).Set(self.gender)
        root_prim.CreateAttribute("body:betas", Sdf.ValueTypeNames.DoubleArray, custom=True, variability=uniform).Set(
            Vt.DoubleArray.FromNumpy(self.betas)
        )
        root_prim.CreateAttribute("body:fps", Sdf.ValueTypeNames.Double, custom=True, variability=uniform).Set(self.fps)
        self._frames_attr = root_prim.CreateAttribute(
            "body:frameNumbers", Sdf.ValueTypeNames.Int64Array, custom=True, variability=uniform
        )

        paths = joint_paths(model.joint_names, parents)
        skeleton = UsdSkel.Skeleton.Define(stage, SKELETON_PATH)
        skeleton.CreateJointsAttr(Vt.TokenArray(paths))
        skeleton.CreateJointNamesAttr(Vt.TokenArray(list(model.joint_names)))
        skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([_translate(j) for j in rest_joints]))
        skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([_translate(o) for o in self._rest_offsets]))

        anim = UsdSkel.Animation.Define(stage, ANIMATION_PATH)
        anim.CreateJointsAttr(Vt.TokenArray(paths))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * len(paths)))
        self._rotations_path = anim.CreateRotationsAttr().GetPath()
        self._translations_path = anim.CreateTranslationsAttr().GetPath()
        UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

        weight_count = int((model.weights > 0.0).sum(axis=1).max())
        k = max(1, min(self.joint_influences, weight_count))
        indices, weights = model.skin_top_k(k)
        self.influence_count = k
        mesh = UsdGeom.Mesh.Define(stage, MESH_PATH)
        points = shaped.astype(np.float32)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(model.faces.shape[0], 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(model.faces.astype(np.int32).reshape(-1)))
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
        binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(indices.reshape(-1)))
        binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(weights.reshape(-1)))
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))

        if self.marker_labels:
            fitted = UsdGeom.Points.Define(stage, FITTED_MARKERS_PATH)
            fitted_prim = fitted.GetPrim()
            self._fitted_points_path = fitted.CreatePointsAttr().GetPath()
            fitted.CreateWidthsAttr(Vt.FloatArray([0.012]))
            fitted.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            residual = UsdGeom.PrimvarsAPI(fitted_prim).CreatePrimvar(
                _RESIDUAL, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex
            )
            self._residual_path = residual.GetAttr().GetPath()
            self._fitted_extent_attr = fitted.CreateExtentAttr()
            self._fitted_lo = np.full(3, np.inf)
            self._fitted_hi = np.full(3, -np.inf)
            fitted_prim.CreateAttribute("markers:labels", Sdf.ValueTypeNames.StringArray, custom=True, variability=uniform).Set(
                Vt.StringArray(list(self.marker_labels))
            )

    def append(
        self,
        local_rotations: np.ndarray,
        translation: np.ndarray,
        frame_numbers: np.ndarray,
        *,
        fitted_markers: np.ndarray | None = None,
        residuals: np.ndarray | None = None,
    ) -> None:
        """Add a chunk of frames.

        Args:
            local_rotations: (n, J, 4) xyzw local joint rotations.
            translation: (n, 3) SMPL `trans` [m].
            frame_numbers: (n,) increasing frame numbers, after any appended before.
            fitted_markers: (n, marker_count, 3) [m], needed when the writer has marker labels.
            residuals: (n, marker_count) [m], NaN where not observed (optional).
        """
        if self._stage is None:
            raise RuntimeError("BodyLayerWriter.append outside its `with` block")
        rot = np.asarray(local_rotations, dtype=np.float64)
        trans = np.asarray(translation, dtype=np.float64)
        frames = np.asarray(frame_numbers, dtype=np.int64).reshape(-1)
        n = frames.shape[0]
        J = self.model.joint_count
        if rot.shape != (n, J, 4) or trans.shape != (n, 3):
            raise ValueError(f"chunk of {n} frames needs rotations {(n, J, 4)} and translation {(n, 3)}, got {rot.shape} / {trans.shape}")
        if n == 0:
            return
        if np.any(np.diff(frames) <= 0) or (self._last_written is not None and frames[0] <= self._last_written):
            raise ValueError("frame numbers must increase across appended chunks")
        if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(trans))):
            raise ValueError("rotations / translation hold NaN or infinite values")
        marker_count = len(self.marker_labels)
        if marker_count:
            if fitted_markers is None:
                raise ValueError("this body layer has marker labels: fitted_markers is required")
            fitted = np.asarray(fitted_markers, dtype=np.float32)
            if fitted.shape != (n, marker_count, 3):
                raise ValueError(f"fitted_markers must be {(n, marker_count, 3)}, got {fitted.shape}")
            res = (
                np.full((n, marker_count), np.nan, dtype=np.float32)
                if residuals is None
                else np.asarray(residuals, dtype=np.float32)
            )
            if res.shape != (n, marker_count):
                raise ValueError(f"residuals must be {(n, marker_count)}, got {res.shape}")
            finite = np.isfinite(fitted).all(axis=-1)
            if finite.any():
                self._fitted_lo = np.minimum(self._fitted_lo, fitted[finite].min(axis=0))
                self._fitted_hi = np.maximum(self._fitted_hi, fitted[finite].max(axis=0))
            self._residuals.append(res)

        quats = rot / np.linalg.norm(rot, axis=-1, keepdims=True)
        quats = np.ascontiguousarray(quats, dtype=np.float32)  # xyzw = GfQuatf's memory order
        offsets = np.broadcast_to(self._rest_offsets, (n, J, 3)).copy()
        offsets[:, 0] = self._rest_joints[0] + trans
        offsets = offsets.astype(np.float32)
        layer = self._stage.GetRootLayer()
        times = frames.astype(np.float64).tolist()
        with Sdf.ChangeBlock():
            for i, time in enumerate(times):
                layer.SetTimeSample(self._rotations_path, time, Vt.QuatfArray.FromNumpy(quats[i]))
                layer.SetTimeSample(self._translations_path, time, Vt.Vec3fArray.FromNumpy(offsets[i]))
                if marker_count:
                    layer.SetTimeSample(self._fitted_points_path, time, Vt.Vec3fArray.FromNumpy(fitted[i]))
                    layer.SetTimeSample(self._residual_path, time, Vt.FloatArray.FromNumpy(res[i]))
        self._frames.append(frames)
        self._last_written = int(frames[-1])

    def _finish(self, stage: Usd.Stage) -> None:
        if not self._frames:
            raise ValueError("a body layer needs at least one frame")
        frames = np.concatenate(self._frames)
        self._frames_attr.Set(Vt.Int64Array.FromNumpy(frames))
        stage.SetStartTimeCode(float(frames[0]))
        stage.SetEndTimeCode(float(frames[-1]))
        residuals = np.concatenate(self._residuals) if self._residuals else None
        stats = residual_stats(residuals)
        if self.marker_labels and np.all(np.isfinite(self._fitted_lo)):
            self._fitted_extent_attr.Set(Vt.Vec3fArray.FromNumpy(np.stack([self._fitted_lo, self._fitted_hi]).astype(np.float32)))
        elif self.marker_labels:
            self._fitted_extent_attr.Set(Vt.Vec3fArray.FromNumpy(np.zeros((2, 3), dtype=np.float32)))
        body = {
            "model": self.model_spec,
            "gender": self.gender,
            "betas": [float(b) for b in self.betas],
            "jointInfluences": int(self.influence_count),
            "frameCount": int(frames.size),
            "residual": stats,
        } | self.custom_data
        stage.GetPrimAtPath(BODY_ROOT_PATH).SetCustomData(_to_vt({"body": body}))
        if self.check is not None:
            self.check(stage)


def write_body_layer(
    path: str | os.PathLike,
    result: SolvedBody,
    provenance: Provenance,
    *,
    model: BodyModel,
    model_spec: str = "default",
    gender: str = "neutral",
    joint_influences: int = DEFAULT_JOINT_INFLUENCES,
    custom_data: Mapping[str, Any] | None = None,
    check: Callable[[Usd.Stage], None] | None = None,
    chunk_frames: int = _CHUNK_FRAMES,
) -> Path:
    """Write `result` as the body layer at `path` (atomically) and return the path.

    Args:
        model: the body model solved with (its joint layout must be SMPL's 24).
        model_spec: how to load that model again ("default" or its file path), stored in the layer.
        joint_influences: most joint influences per vertex written (config `output.joint_influences`).
        custom_data: extra plain data merged into the SkelRoot's customData["body"].
        check: optional callable(stage) run on the complete stage before it is saved (e.g. a
            validation that raises); raising there leaves nothing behind.
    """
    if result.joint_count != model.joint_count:
        raise ValueError(f"result has {result.joint_count} joints, the body model {model.joint_count}")
    if result.frame_count == 0:
        raise ValueError("a body layer needs at least one frame")
    with BodyLayerWriter(
        path,
        model,
        result.betas,
        provenance,
        fps=result.fps,
        first_frame=int(result.frame_numbers[0]),
        last_frame=int(result.frame_numbers[-1]),
        model_spec=model_spec,
        gender=gender,
        marker_labels=result.marker_labels if result.fitted_markers is not None else (),
        joint_influences=joint_influences,
        custom_data=custom_data,
        check=check,
    ) as writer:
        for start in range(0, result.frame_count, max(1, int(chunk_frames))):
            sl = slice(start, start + max(1, int(chunk_frames)))
            writer.append(
                result.local_rotations[sl],
                result.translation[sl],
                result.frame_numbers[sl],
                fitted_markers=None if result.fitted_markers is None else result.fitted_markers[sl],
                residuals=None if result.residuals is None else result.residuals[sl],
            )
    return Path(path)


def _uniform(prim: Usd.Prim, name: str, path: Path) -> Any:
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        raise InputError(f"{path}: not a body layer (missing attribute {name})")
    return attr.Get()


def read_body_layer(path: str | os.PathLike, *, markers: bool = True, hands: bool = False) -> BodyLayer:
    """Read a body layer written by `write_body_layer` (model spec, shape, motion, fitted markers).

    Args:
        markers: also read the fitted markers and residuals (skip them when only the motion is needed).
        hands: keep a 52-joint layer's fingers (else `BodyLayer.body_only`: SMPL's 24 joints).
    Raises InputError (one line, naming the file) when the file is missing or not a body layer.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no body layer here (run the solve stage first)")
    try:
        stage = open_layer_stage(path)
    except (OSError, Tf.ErrorException) as err:
        raise InputError(f"{path}: not a USD layer ({' '.join(str(err).split())})") from None
    root = stage.GetPrimAtPath(BODY_ROOT_PATH)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON_PATH))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION_PATH))
    if not root or not root.IsA(UsdSkel.Root) or not skeleton or not anim:
        raise InputError(f"{path}: not a body layer (no SkelRoot / Skeleton / SkelAnimation under {BODY_ROOT_PATH})")
    model_spec = str(_uniform(root, "body:model", path))
    gender = str(_uniform(root, "body:gender", path))
    betas = np.asarray(_uniform(root, "body:betas", path), dtype=np.float64)
    frames = np.asarray(_uniform(root, "body:frameNumbers", path), dtype=np.int64)
    fps = float(_uniform(root, "body:fps", path))
    joint_names = tuple(str(t) for t in skeleton.GetJointNamesAttr().Get() or ())
    rest = skeleton.GetRestTransformsAttr().Get()
    bind = skeleton.GetBindTransformsAttr().Get()
    joint_count = len(joint_names)
    if joint_count == 0 or rest is None or bind is None or len(rest) != joint_count or len(bind) != joint_count:
        raise InputError(f"{path}: body layer skeleton is incomplete")
    rest_joints = np.array([m.ExtractTranslation() for m in bind], dtype=np.float64)
    root_rest = np.array(rest[0].ExtractTranslation(), dtype=np.float64)

    layer = stage.GetRootLayer()
    rot_path = anim.GetRotationsAttr().GetPath()
    trans_path = anim.GetTranslationsAttr().GetPath()
    if layer.GetNumTimeSamplesForPath(rot_path) != frames.size or layer.GetNumTimeSamplesForPath(trans_path) != frames.size:
        raise InputError(f"{path}: body layer has {layer.GetNumTimeSamplesForPath(rot_path)} samples for {frames.size} frames")
    rotations = np.empty((frames.size, joint_count, 4), dtype=np.float64)
    translation = np.empty((frames.size, 3), dtype=np.float64)
    times = frames.astype(np.float64).tolist()
    try:
        for i, time in enumerate(times):
            rotations[i] = np.asarray(layer.QueryTimeSample(rot_path, time), dtype=np.float32).reshape(joint_count, 4)
            translation[i] = np.asarray(layer.QueryTimeSample(trans_path, time)[0], dtype=np.float32)
    except (TypeError, ValueError, IndexError) as err:
        raise InputError(f"{path}: body layer samples do not match its {joint_count} joints ({err})") from None
    translation -= root_rest

    custom = plain_data(dict(root.GetCustomData())).get("body", {})
    labels: tuple[str, ...] = ()
    fitted = residuals = None
    points_prim = stage.GetPrimAtPath(FITTED_MARKERS_PATH)
    if markers and points_prim:
        labels = tuple(str(s) for s in (points_prim.GetAttribute("markers:labels").Get() or ()))
        points_path = UsdGeom.Points(points_prim).GetPointsAttr().GetPath()
        res_path = UsdGeom.PrimvarsAPI(points_prim).GetPrimvar(_RESIDUAL).GetAttr().GetPath()
        marker_count = len(labels)
        fitted = np.empty((frames.size, marker_count, 3), dtype=np.float64)
        residuals = np.empty((frames.size, marker_count), dtype=np.float64)
        for i, time in enumerate(times):
            fitted[i] = np.asarray(layer.QueryTimeSample(points_path, time), dtype=np.float32).reshape(marker_count, 3)
            residuals[i] = np.asarray(layer.QueryTimeSample(res_path, time), dtype=np.float32)
    layer_read = BodyLayer(
        path=path,
        model_spec=model_spec,
        gender=gender,
        betas=betas,
        local_rotations=rotations,
        translation=translation,
        fps=fps,
        frame_numbers=frames,
        joint_names=joint_names,
        rest_joints=rest_joints,
        marker_labels=labels,
        fitted_markers=fitted,
        residuals=residuals,
        stats=dict(custom.get("residual", {}) or {}),
        excluded_markers=tuple((custom.get("solve") or {}).get("excludedMarkers") or ()),
    )
    return layer_read if hands else layer_read.body_only()


def read_body_custom_data(path: str | os.PathLike) -> dict[str, Any]:
    """The body prim's `body` customData (residual statistics, solve notes) as plain data."""
    stage = open_layer_stage(path)
    prim = stage.GetPrimAtPath(BODY_ROOT_PATH)
    return (plain_data(dict(prim.GetCustomData())) if prim else {}).get("body", {}) or {}
