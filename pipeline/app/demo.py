"""The built-in demo take: a procedural walk on the shipped body, captured as a real C3D.

Nothing comes from outside the package: the body is the default model with a fixed shape, the
motion a walk cycle made of joint rotations within anatomical limits (hip flexion +-22 deg, knee
flexion 5..60 deg, ankle +-10 deg, arm swing +-18 deg, elbows -2..10 deg beyond the A-pose, a little pelvis yaw and
counter-twist of the spine), the feet kept on the floor frame by frame, walking along +Z at
~1.2 m/s. Markers are the `cmu41` layout: each label's rest position (patch centroid pushed
`distance_from_skin` along the normal) is skinned with its patch's mean skin weights, so markers
ride the skin like real ones. The C3D is written like a real CMU take: millimetres, Z-up,
labels with a subject prefix (`Demo:LFHD`), 120 Hz. `pipeline demo --hands` writes `demo_hands.c3d`:
the same walk on the 52-joint body, its fingers moving through open, fist, point and pinch, with
the hand glove markers (`hands_glove`: back of the hand, a tip and a middle marker per finger).

    path = write_demo_take("out")          # out/demo_walk.c3d
    summary = run_demo("out", config)      # + pipeline run on it
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import atomic_path
from pipeline.core.body import BodyModel, load_body_model
from pipeline.core.body.forward import global_transforms
from pipeline.core.config import Config
from pipeline.core.normals import vertex_normals
from pipeline.core.rig.quat import rotvec_to_unitquat, unitquat_multiply, unitquat_to_rotmat

__all__ = [
    "DEMO_TAKE_NAME",
    "DEMO_HANDS_TAKE_NAME",
    "DEMO_BETAS",
    "DemoTake",
    "make_demo",
    "walk_motion",
    "skin_points",
    "demo_markers",
    "write_c3d",
    "write_demo_take",
    "run_demo",
]

DEMO_TAKE_NAME = "demo_walk"
DEMO_HANDS_TAKE_NAME = "demo_hands"
DEMO_SUBJECT = "Demo"
DEMO_BETAS = np.array([0.6, -0.4, 0.3, 0.0, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0])
"""The demo subject's shape coefficients (a mildly non-average adult)."""

# Pipeline frame (Y-up, +Z forward) -> C3D lab frame (Z-up, -Y forward), metres -> millimetres.
_PIPELINE_TO_C3D = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_FORWARD = np.array([0.0, 0.0, 1.0])
_UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True, eq=False)
class DemoTake:
    """The synthetic take's ground truth.

    Attributes:
        betas: (10,) shape coefficients.
        local_rotations: (F, 24, 4) xyzw local joint rotations.
        translation: (F, 3) SMPL `trans` [m], Y-up.
        fps: frame rate [Hz].
        labels: (M,) cmu41 labels.
        markers: (F, M, 3) marker positions [m], Y-up.
    """

    betas: np.ndarray
    local_rotations: np.ndarray
    translation: np.ndarray
    fps: float
    labels: tuple[str, ...]
    markers: np.ndarray

    @property
    def frame_count(self) -> int:
        return int(self.local_rotations.shape[0])


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(F, 4) xyzw rotations by `angle` (F,) [rad] about the unit `axis` (3,)."""
    axis = axis / np.linalg.norm(axis)
    return rotvec_to_unitquat(angle[:, None] * axis[None, :])


def _hinge(bone: np.ndarray, toward: np.ndarray = _FORWARD) -> np.ndarray:
    """The axis about which a positive rotation swings `bone` toward `toward` (rest frame)."""
    axis = np.cross(bone, toward)
    return axis / np.linalg.norm(axis)


def skin_points(
    model: BodyModel, rest_joints: np.ndarray, rotmats: np.ndarray, points: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """Linear blend skinning of rest points.

    Args:
        rest_joints: (J, 3) shaped rest joints [m].
        rotmats: (F, J, 3, 3) local rotations.
        points: (P, 3) rest positions [m]; weights: (P, J) skin weights (rows sum to 1).
    Returns:
        (F, P, 3) posed positions [m] (without the root translation).
    """
    G = global_transforms(model.parents, rotmats, rest_joints)
    A = G.copy()
    A[..., :3, 3] -= np.einsum("fjab,jb->fja", G[..., :3, :3], rest_joints)
    T = np.einsum("pj,fjab->fpab", weights, A)
    return np.einsum("fpab,pb->fpa", T[..., :3, :3], points) + T[..., :3, 3]


def walk_motion(model: BodyModel, betas: np.ndarray, *, fps: float = 120.0, seconds: float = 4.0,
                cadence_hz: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """A walk cycle: local rotations (F, 24, 4) xyzw and SMPL `trans` (F, 3) [m], feet on y = 0."""
    frame_count = max(2, int(round(seconds * fps)))
    t = np.arange(frame_count) / fps
    phase = 2.0 * np.pi * cadence_hz * t
    J = model.joint_count
    joints = model.rest_joints(betas)
    names = {n: i for i, n in enumerate(model.joint_names)}
    bone = lambda a, b: joints[names[b]] - joints[names[a]]  # noqa: E731
    deg = np.deg2rad
    quats = np.zeros((frame_count, J, 4))
    quats[..., 3] = 1.0

    def turn(joint: str, axis: np.ndarray, angle: np.ndarray) -> None:
        j = names[joint]
        quats[:, j] = unitquat_multiply(_axis_angle(axis, angle), quats[:, j])

    for side, offset in (("left", 0.0), ("right", np.pi)):
        p = phase + offset
        thigh = bone(f"{side}_hip", f"{side}_knee")
        shank = bone(f"{side}_knee", f"{side}_ankle")
        upper_arm = bone(f"{side}_shoulder", f"{side}_elbow")
        forearm = bone(f"{side}_elbow", f"{side}_wrist")
        turn(f"{side}_hip", _hinge(thigh), deg(22.0) * np.sin(p))
        swing = np.clip(np.cos(p - 0.35), 0.0, None) ** 2  # knee bends in the swing phase
        turn(f"{side}_knee", _hinge(shank), -deg(5.0 + 55.0 * swing))
        turn(f"{side}_ankle", _hinge(shank), deg(10.0) * np.sin(p - 0.9))
        turn(f"{side}_shoulder", _hinge(upper_arm), deg(18.0) * np.sin(p + np.pi))
        # The A-pose rest already bends the elbows ~30 deg: a little more in the forward swing.
        turn(f"{side}_elbow", _hinge(forearm), deg(4.0 + 6.0 * np.sin(p + np.pi)))
    turn("pelvis", _UP, deg(5.0) * np.sin(phase))
    turn("pelvis", _FORWARD, deg(2.5) * np.sin(phase))
    for spine in ("spine1", "spine2", "spine3"):
        turn(spine, _UP, -deg(2.0) * np.sin(phase))
    turn("neck", _UP, deg(1.0) * np.sin(phase))
    turn("head", np.array([1.0, 0.0, 0.0]), deg(3.0) * np.sin(2.0 * phase))

    speed = 0.65 * 2.0 * cadence_hz  # step length x steps per second
    trans = np.zeros((frame_count, 3))
    trans[:, 0] = 0.02 * np.sin(phase)
    trans[:, 2] = speed * t
    # Feet on the floor: lift each frame so the lowest sole vertex is at y = 0.
    shaped = model.shaped_vertices(betas)
    soles = np.flatnonzero(shaped[:, 1] < shaped[:, 1].min() + 0.04)
    soles_posed = skin_points(model, joints, unitquat_to_rotmat(quats), shaped[soles], model.weights[soles])
    trans[:, 1] = -soles_posed[..., 1].min(axis=1)
    return quats, trans


def demo_markers(model: BodyModel, betas: np.ndarray, quats: np.ndarray, trans: np.ndarray,
                 layout_name: str = "cmu41") -> tuple[tuple[str, ...], np.ndarray]:
    """Marker labels and trajectories (F, M, 3) [m] of a layout (a body set, or `hands_<set>`)
    riding the skin of the posed body."""
    from pipeline.core.markers.hands import load_hand_layout
    from pipeline.core.markers.layout import load_layout

    if layout_name.startswith("hands_"):
        layout = load_hand_layout(layout_name[len("hands_"):])
    else:
        layout = load_layout(layout_name)
    shaped = model.shaped_vertices(betas)
    normals = vertex_normals(shaped, model.faces)
    rest_markers = layout.marker_positions(shaped, normals)
    weights = np.stack([model.weights[np.asarray(patch)].mean(axis=0) for patch in layout.patches])
    weights /= weights.sum(axis=1, keepdims=True)
    joints = model.rest_joints(betas)
    markers = skin_points(model, joints, unitquat_to_rotmat(quats), rest_markers, weights)
    return tuple(layout.labels), markers + trans[:, None, :]


def write_c3d(path: str | os.PathLike, markers: np.ndarray, labels: tuple[str, ...], fps: float,
              *, subject: str = DEMO_SUBJECT) -> Path:
    """Write markers (F, M, 3) [m, Y-up] as a C3D like a real take: mm, Z-up, `Subject:LABEL`."""
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(f"{subject}:{label}" for label in labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    lab = np.asarray(markers, dtype=np.float64) @ _PIPELINE_TO_C3D.T * 1000.0  # (F, M, 3)
    points = np.ones((4, lab.shape[1], lab.shape[0]))
    points[:3] = np.transpose(lab, (2, 1, 0))
    c3d["data"]["points"] = points
    path = Path(path)
    with atomic_path(path) as tmp:
        c3d.write(str(tmp))
    return path


def make_demo(*, fps: float = 120.0, seconds: float = 4.0, model: BodyModel | None = None,
              hands: bool = False) -> DemoTake:
    """The demo take's ground truth (motion, shape and markers). With `hands`: on the 52-joint
    body, both hands' fingers moving open -> fist -> point -> pinch -> open over the take, the
    hand glove markers (`hands_glove`) beside the cmu41 ones."""
    if model is None:
        model = load_body_model("default", hands=hands)
    betas = DEMO_BETAS[: model.shape_count]
    quats, trans = walk_motion(model, betas, fps=fps, seconds=seconds)
    if hands:
        quats = _moving_fingers(model, betas, quats)
    labels, markers = demo_markers(model, betas, quats, trans)
    if hands:
        hand_labels, hand_markers = demo_markers(model, betas, quats, trans, layout_name="hands_glove")
        labels, markers = labels + hand_labels, np.concatenate([markers, hand_markers], axis=1)
    return DemoTake(betas=betas, local_rotations=quats, translation=trans, fps=fps, labels=labels, markers=markers)


DEMO_HAND_POSES = ("open", "fist", "point", "pinch", "open")
"""The synergies (`stages.solve.hand_poses.SYNERGIES`) the demo's fingers move through."""


def _moving_fingers(model: BodyModel, betas: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """The walk's rotations (F, 52, 4) with both hands' fingers moving through `DEMO_HAND_POSES`
    (the left hand half a pose behind the right)."""
    from stages.solve.hand_poses import with_moving_fingers

    lag = quats.shape[0] // (2 * (len(DEMO_HAND_POSES) - 1))
    return with_moving_fingers(model, quats, list(DEMO_HAND_POSES), betas=betas, left_lag=lag)


def write_demo_take(out_dir: str | os.PathLike, *, fps: float = 120.0, seconds: float = 4.0, hands: bool = False) -> Path:
    """Write the demo take as `<out_dir>/demo_walk.c3d` (`demo_hands.c3d` with hands) and return its path."""
    demo = make_demo(fps=fps, seconds=seconds, hands=hands)
    name = DEMO_HANDS_TAKE_NAME if hands else DEMO_TAKE_NAME
    return write_c3d(Path(out_dir) / f"{name}.c3d", demo.markers, demo.labels, demo.fps)


def run_demo(out_dir: str | os.PathLike, config: Config, *, fps: float = 120.0, seconds: float = 4.0,
             hands: bool = False, **options: Any) -> dict[str, Any]:
    """Write the demo take and run the pipeline on it (the default garment when simulate exists)."""
    from .runner import run_take

    source = write_demo_take(out_dir, fps=fps, seconds=seconds, hands=hands)
    summary = run_take(source, out_dir, config, **options)
    return summary | {"source": str(source)}
