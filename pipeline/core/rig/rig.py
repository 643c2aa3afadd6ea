"""Target rigs: a skeleton plus an optional skinned mesh, and the loaders behind `--rig`.

`load_rig` accepts the built-in names (`anny`: the full 104-bone Anny character; `body`: the
24-joint default body itself) and the rig files core reads itself (`.bvh` skeletons). Readers for
other file types are passed in by the layers that own them: `usd_out.rig.load_rig` is this loader
with UsdSkel `.usd/.usda/.usdc/.usdz` added (core imports no pxr), and is the one `--rig` uses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

from pipeline.core.errors import InputError
from .motion import Skeleton

__all__ = ["RigMesh", "Rig", "BUILTIN_RIGS", "RIG_FILE_READERS", "RigReader", "load_rig", "body_rig", "bvh_rig", "rig_label"]

BUILTIN_RIGS: tuple[str, ...] = ("anny", "body")
"""Rig names `load_rig` knows without a file."""


@dataclass(frozen=True, eq=False)
class RigMesh:
    """A skinned mesh in the rig's rest (bind) pose.

    Attributes:
        points: (V, 3) rest vertex positions [m], world frame.
        face_vertex_counts: (Fc,) vertices per face.
        face_vertex_indices: (sum of counts,) vertex ids, counter-clockwise seen from outside.
        joint_indices: (V, K) influencing joint ids (into the rig's skeleton).
        joint_weights: (V, K) influence weights, each row sums to 1.
        name: the mesh's name.
    """

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    name: str = "mesh"

    @property
    def vertex_count(self) -> int:
        return int(self.points.shape[0])

    @property
    def influence_count(self) -> int:
        return int(self.joint_indices.shape[1])


@dataclass(frozen=True, eq=False)
class Rig:
    """A retarget target.

    Attributes:
        name: short label used in file and prim names (`retarget_<name>.usdc`).
        skeleton: its joints in the rest pose (world-aligned rest frames, see `motion.py`).
        mesh: the skinned mesh, if the rig has one.
        source: where it came from (a path or a build description).
    """

    name: str
    skeleton: Skeleton
    mesh: RigMesh | None = None
    source: str = ""


def rig_label(spec: str | Path) -> str:
    """A file- and prim-safe rig name from a built-in name or a path ("my rig.usd" -> "my_rig")."""
    text = str(spec)
    stem = text if text in BUILTIN_RIGS else Path(text).stem
    label = re.sub(r"[^A-Za-z0-9_]", "_", stem) or "rig"
    return label if label[0].isalpha() or label[0] == "_" else f"rig_{label}"


def body_rig(model=None, betas: np.ndarray | None = None, *, name: str = "body") -> Rig:
    """The body model itself as a rig: its 24 joints and skinned mesh (top-4 weights)."""
    if model is None:
        from pipeline.core.body import load_body_model

        model = load_body_model("default")
    vertices = model.v_template if betas is None else model.shaped_vertices(betas)
    joints = model.rest_joints(betas)
    indices, weights = model.skin_top_k(4)
    faces = np.asarray(model.faces, dtype=np.int32)
    mesh = RigMesh(
        points=np.asarray(vertices, dtype=np.float64),
        face_vertex_counts=np.full(len(faces), 3, dtype=np.int32),
        face_vertex_indices=faces.reshape(-1),
        joint_indices=indices,
        joint_weights=weights,
        name="body",
    )
    skeleton = Skeleton(joint_names=model.joint_names, parents=model.parents, rest_positions=joints, name=name)
    return Rig(name=name, skeleton=skeleton, mesh=mesh, source=model.source)


def bvh_rig(path: str | Path, *, scale: float | str = "auto") -> Rig:
    """A BVH file's skeleton (its rest pose; the motion is ignored) as a rig."""
    from .bvh import read_bvh

    motion = read_bvh(path, scale=scale)
    label = rig_label(path)
    return Rig(name=label, skeleton=motion.skeleton.replace(name=label), mesh=None, source=str(path))


RigReader = Callable[[Path], Rig]
"""Reads one rig file (an existing or missing path; raises InputError for a bad file)."""


RIG_FILE_READERS: Mapping[str, RigReader] = MappingProxyType({".bvh": bvh_rig})
"""Rig file readers core has, by lower-case suffix (read-only: a larger table is passed, not patched in)."""


def load_rig(spec: str | Path, *, body_model=None, readers: Mapping[str, RigReader] | None = None) -> Rig:
    """A rig by built-in name ("anny", "body") or file, read by the reader of its suffix.

    Args:
        spec: a built-in rig name or a rig file path.
        body_model: the body model of the "body" rig (the default body when None).
        readers: lower-case suffix -> reader; `RIG_FILE_READERS` (.bvh) when None. Callers that
            may import more (USD) pass a larger table, and the error messages list its suffixes.
    """
    text = str(spec)
    if text == "anny":
        from .anny_rig import load_anny_rig

        return load_anny_rig()
    if text == "body":
        return body_rig(body_model)
    return rig_reader(text, readers)(Path(text).expanduser())


def rig_reader(spec: str | Path, readers: Mapping[str, RigReader] | None = None) -> RigReader | None:
    """The reader `load_rig` uses for `spec`: None for a built-in rig, the reader of a rig file's
    suffix; InputError for an unknown name or an unsupported file type (nothing is read)."""
    readers = RIG_FILE_READERS if readers is None else readers
    text = str(spec)
    if text in BUILTIN_RIGS:
        return None
    path = Path(text).expanduser()
    reader = readers.get(path.suffix.lower())
    if reader is not None:
        return reader
    if not path.suffix and not path.exists():
        raise InputError(f"{text}: unknown rig; built-in rigs: {', '.join(BUILTIN_RIGS)}, or a {_file_kinds(readers)} file")
    raise InputError(f"{path}: unsupported rig file type {path.suffix!r} (expected {', '.join(readers)})")


def _file_kinds(readers: Mapping[str, RigReader]) -> str:
    """One suffix per reader, its first (".bvh / .usd" for BVH plus the four USD suffixes)."""
    first: dict[RigReader, str] = {}
    for suffix, reader in readers.items():
        first.setdefault(reader, suffix)
    return " / ".join(first.values())
