"""Skeletons and skeletal motion: the common motion type of the solve, retarget and BVH code.

Convention (SMPL's, also BVH's): in the rest pose every joint frame is aligned with the world
frame, so a joint's rest offset from its parent is `rest_positions[j] - rest_positions[parent]`
and its local rotation is relative to the parent, expressed in that world-aligned rest frame.
Formats whose joints carry their own orientations (UsdSkel, Anny's bones) keep them in
`Skeleton.rest_orientations` and convert at their boundary. Units: metres, seconds; quaternions xyzw;
Y-up, +Z forward, +X = the subject's left.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from .quat import (
    unitquat_conjugate,
    unitquat_identity,
    unitquat_multiply,
    unitquat_normalize,
    unitquat_rotate,
    unitquat_slerp,
)

__all__ = [
    "Skeleton",
    "SkeletalMotion",
    "forward_kinematics",
    "world_to_local_rotations",
    "check_parents",
]


def _normalise_tree(obj: Any) -> None:
    """Coerce and check the hierarchy fields shared by Skeleton and SkeletalMotion (frozen dataclasses)."""
    object.__setattr__(obj, "joint_names", tuple(str(n) for n in obj.joint_names))
    object.__setattr__(obj, "parents", np.asarray(obj.parents, dtype=np.int64))
    object.__setattr__(obj, "rest_positions", np.asarray(obj.rest_positions, dtype=np.float64))
    problem = check_parents(obj.parents)
    if problem is not None:
        raise ValueError(problem)
    J = obj.parents.shape[0]
    if len(obj.joint_names) != J or obj.rest_positions.shape != (J, 3):
        raise ValueError(
            f"{len(obj.joint_names)} names, parents {obj.parents.shape}, rest_positions "
            f"{obj.rest_positions.shape} do not describe the same {J} joints"
        )


def _rest_offsets(parents: np.ndarray, rest_positions: np.ndarray) -> np.ndarray:
    offsets = rest_positions.copy()
    offsets[1:] -= rest_positions[parents[1:]]
    return offsets


def check_parents(parents: np.ndarray) -> str | None:
    """Why `parents` (J,) is not a valid topologically ordered tree, or None if it is."""
    parents = np.asarray(parents)
    if parents.ndim != 1 or parents.size == 0:
        return f"parents must be a non-empty (J,) array, got shape {parents.shape}"
    if parents[0] != -1:
        return "joint 0 must be the root (parent -1)"
    for j in range(1, parents.size):
        if not 0 <= parents[j] < j:
            return f"joint {j} has parent {int(parents[j])}; parents must come before their children"
    return None


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in its rest pose.

    Attributes:
        joint_names: (J,) unique joint names.
        parents: (J,) parent index, -1 for the root; parents come before children.
        rest_positions: (J, 3) world joint positions in the rest pose [m].
        end_offsets: (J, 3) tip of each leaf joint's bone relative to the joint [m] (BVH End Site),
            NaN rows where a joint has none; or None.
        rest_orientations: (J, 4) world orientation of each joint's own frame in the rest pose
            (xyzw), for formats with oriented joints (UsdSkel, Anny); None = world-aligned frames.
        bvh_layout: how a BVH file laid out this skeleton's channels (kept for exact export), or None.
        name: a short label for reports (file stem, "anny", "body").
    """

    joint_names: tuple[str, ...]
    parents: np.ndarray
    rest_positions: np.ndarray
    end_offsets: np.ndarray | None = None
    rest_orientations: np.ndarray | None = None
    bvh_layout: Any = None
    name: str = ""

    def __post_init__(self) -> None:
        _normalise_tree(self)

    @property
    def joint_count(self) -> int:
        return int(self.parents.shape[0])

    @property
    def rest_offsets(self) -> np.ndarray:
        """(J, 3) offset of each joint from its parent at rest [m]; the root's is its position."""
        return _rest_offsets(self.parents, self.rest_positions)

    def index(self, name: str) -> int:
        return self.joint_names.index(name)

    def children(self) -> list[list[int]]:
        kids: list[list[int]] = [[] for _ in range(self.joint_count)]
        for j in range(1, self.joint_count):
            kids[int(self.parents[j])].append(j)
        return kids

    def descendants_mask(self, joint: int) -> np.ndarray:
        """(J,) bool: `joint` and every joint below it."""
        mask = np.zeros(self.joint_count, dtype=bool)
        mask[joint] = True
        for j in range(joint + 1, self.joint_count):
            mask[j] = mask[self.parents[j]]
        return mask

    def replace(self, **changes: Any) -> "Skeleton":
        return dataclasses.replace(self, **changes)


def forward_kinematics(
    parents: np.ndarray,
    local_rotations: np.ndarray,
    offsets: np.ndarray,
    root_positions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """World rotations and positions of a world-aligned-rest skeleton.

    Args:
        parents: (J,) parent indices, parents before children.
        local_rotations: (F, J, 4) xyzw rotations relative to the parent.
        offsets: (J, 3) or (F, J, 3) joint offsets from the parent in the rest frame [m].
        root_positions: (F, 3) world position of joint 0 [m].
    Returns:
        world rotations (F, J, 4) and world positions (F, J, 3) [m].
    """
    local_rotations = np.asarray(local_rotations, dtype=np.float64)
    F, J = local_rotations.shape[:2]
    offsets = np.broadcast_to(np.asarray(offsets, dtype=np.float64), (F, J, 3))
    world_rot = np.empty((F, J, 4))
    world_pos = np.empty((F, J, 3))
    world_rot[:, 0] = local_rotations[:, 0]
    world_pos[:, 0] = root_positions
    for j in range(1, J):
        p = parents[j]
        world_rot[:, j] = unitquat_multiply(world_rot[:, p], local_rotations[:, j])
        world_pos[:, j] = world_pos[:, p] + unitquat_rotate(world_rot[:, p], offsets[:, j])
    return world_rot, world_pos


def world_to_local_rotations(parents: np.ndarray, world_rotations: np.ndarray) -> np.ndarray:
    """Local rotations (F, J, 4) relative to the parent from world rotations (F, J, 4)."""
    local = np.empty_like(world_rotations)
    local[:, 0] = world_rotations[:, 0]
    local[:, 1:] = unitquat_multiply(unitquat_conjugate(world_rotations[:, parents[1:]]), world_rotations[:, 1:])
    return unitquat_normalize(local)


@dataclass(frozen=True, eq=False)
class SkeletalMotion:
    """Joint rotations over time on a skeleton whose rest frames are world-aligned.

    Attributes:
        joint_names: (J,) joint names.
        parents: (J,) parent index, -1 for the root; parents come before children.
        rest_positions: (J, 3) world joint positions in the rest pose [m].
        local_rotations: (F, J, 4) xyzw rotation of each joint relative to its parent, in the
            rest frame (the SMPL convention); identity = rest pose.
        root_translation: (F, 3) world position of the root joint [m].
        fps: frames per second [Hz].
        joint_offsets: (F, J, 3) animated offsets from the parent [m] for skeletons whose joints
            translate (BVH position channels on non-root joints); None = the rest offsets.
        end_offsets: (J, 3) leaf bone tips [m] (NaN rows where none), or None.
        rest_orientations: (J, 4) xyzw rest orientation of each joint's own frame, or None.
        bvh_layout: the BVH channel layout read from a file (for an exact export), or None.
        name: a short label (source file stem, rig name).
    """

    joint_names: tuple[str, ...]
    parents: np.ndarray
    rest_positions: np.ndarray
    local_rotations: np.ndarray
    root_translation: np.ndarray
    fps: float
    joint_offsets: np.ndarray | None = None
    end_offsets: np.ndarray | None = None
    rest_orientations: np.ndarray | None = None
    bvh_layout: Any = None
    name: str = ""

    def __post_init__(self) -> None:
        _normalise_tree(self)
        object.__setattr__(self, "local_rotations", np.asarray(self.local_rotations, dtype=np.float64))
        object.__setattr__(self, "root_translation", np.asarray(self.root_translation, dtype=np.float64))
        object.__setattr__(self, "fps", float(self.fps))
        J = self.parents.shape[0]
        F = self.local_rotations.shape[0] if self.local_rotations.ndim == 3 else -1
        if self.local_rotations.shape != (F, J, 4) or self.root_translation.shape != (F, 3):
            raise ValueError(
                f"local_rotations {self.local_rotations.shape} / root_translation "
                f"{self.root_translation.shape} do not match {J} joints"
            )
        if self.joint_offsets is not None and np.shape(self.joint_offsets) != (F, J, 3):
            raise ValueError(f"joint_offsets must be {(F, J, 3)}, got {np.shape(self.joint_offsets)}")
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")

    @classmethod
    def from_skeleton(
        cls,
        skeleton: Skeleton,
        local_rotations: np.ndarray,
        root_translation: np.ndarray,
        fps: float,
        joint_offsets: np.ndarray | None = None,
    ) -> "SkeletalMotion":
        return cls(
            joint_names=skeleton.joint_names,
            parents=skeleton.parents,
            rest_positions=skeleton.rest_positions,
            local_rotations=local_rotations,
            root_translation=root_translation,
            fps=fps,
            joint_offsets=joint_offsets,
            end_offsets=skeleton.end_offsets,
            rest_orientations=skeleton.rest_orientations,
            bvh_layout=skeleton.bvh_layout,
            name=skeleton.name,
        )

    @classmethod
    def rest(cls, skeleton: Skeleton, frame_count: int = 1, fps: float = 30.0) -> "SkeletalMotion":
        """The rest pose held for `frame_count` frames."""
        return cls.from_skeleton(
            skeleton,
            unitquat_identity(frame_count, skeleton.joint_count),
            np.repeat(skeleton.rest_positions[:1], frame_count, axis=0),
            fps,
        )

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton(
            joint_names=self.joint_names,
            parents=self.parents,
            rest_positions=self.rest_positions,
            end_offsets=self.end_offsets,
            rest_orientations=self.rest_orientations,
            bvh_layout=self.bvh_layout,
            name=self.name,
        )

    @property
    def frame_count(self) -> int:
        return int(self.local_rotations.shape[0])

    @property
    def joint_count(self) -> int:
        return int(self.parents.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return max(self.frame_count - 1, 0) / self.fps

    @property
    def rest_offsets(self) -> np.ndarray:
        """(J, 3) offset of each joint from its parent at rest [m]; the root's is its position."""
        return _rest_offsets(self.parents, self.rest_positions)

    def offsets(self) -> np.ndarray:
        """(J, 3) rest offsets or (F, J, 3) animated offsets [m]."""
        return self.rest_offsets if self.joint_offsets is None else self.joint_offsets

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (F, J, 4) and positions (F, J, 3) [m] of every joint."""
        return forward_kinematics(self.parents, self.local_rotations, self.offsets(), self.root_translation)

    def world_positions(self) -> np.ndarray:
        """(F, J, 3) world joint positions [m]."""
        return self.world()[1]

    def replace(self, **changes: Any) -> "SkeletalMotion":
        return dataclasses.replace(self, **changes)

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> "SkeletalMotion":
        """A slice of the frames (fps divided by `step`)."""
        sl = slice(start, stop, step)
        return self.replace(
            local_rotations=self.local_rotations[sl],
            root_translation=self.root_translation[sl],
            joint_offsets=None if self.joint_offsets is None else self.joint_offsets[sl],
            fps=self.fps / step,
        )

    def resampled(self, fps: float) -> "SkeletalMotion":
        """The motion at another rate: slerp of rotations, linear translations, same duration."""
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if self.frame_count < 2 or abs(fps - self.fps) < 1e-9:
            return self.replace(fps=fps)
        count = int(np.floor(self.duration * fps + 1e-6)) + 1
        t = np.arange(count) * (self.fps / fps)
        i0 = np.minimum(np.floor(t).astype(int), self.frame_count - 2)
        w = t - i0
        rot = unitquat_slerp(self.local_rotations[i0], self.local_rotations[i0 + 1], w[:, None])
        lerp = lambda a: a[i0] + (a[i0 + 1] - a[i0]) * w.reshape(-1, *([1] * (a.ndim - 1)))  # noqa: E731
        return self.replace(
            local_rotations=rot,
            root_translation=lerp(self.root_translation),
            joint_offsets=None if self.joint_offsets is None else lerp(self.joint_offsets),
            fps=fps,
        )
