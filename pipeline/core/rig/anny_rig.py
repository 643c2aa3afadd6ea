"""The built-in full Anny rig: Anny's own 104-bone skeleton and detailed skinned mesh.

Shipped as `pipeline/assets/rig_anny.npz` (float32, compressed), rebuilt from the `anny` package
with `python -m pipeline.core.rig.build_anny_rig`. In our frame (Y-up, +Z forward, metres), mean adult
phenotype, Anny's rest (A-)pose, soles at y = 0.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline.core.errors import InputError
from .motion import Skeleton
from .rig import Rig, RigMesh
from ..paths import ASSETS_DIR

__all__ = ["ANNY_RIG_PATH", "load_anny_rig"]

ANNY_RIG_PATH = ASSETS_DIR / "rig_anny.npz"

_KEYS = (
    "joint_names", "parents", "rest_positions", "rest_orientations", "end_offsets",
    "points", "faces", "joint_indices", "joint_weights",
)


@lru_cache(maxsize=2)
def _load(path: Path) -> Rig:
    if not path.is_file():
        raise InputError(f"{path}: Anny rig asset missing; rebuild it with `python -m pipeline.core.rig.build_anny_rig`")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in _KEYS}
            source = str(data["source"]) if "source" in data.files else str(path)
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"{path}: cannot read the Anny rig ({type(err).__name__}: {err})") from None
    skeleton = Skeleton(
        joint_names=tuple(str(n) for n in arrays["joint_names"]),
        parents=arrays["parents"].astype(np.int64),
        rest_positions=arrays["rest_positions"].astype(np.float64),
        end_offsets=arrays["end_offsets"].astype(np.float64),
        rest_orientations=arrays["rest_orientations"].astype(np.float64),
        name="anny",
    )
    faces = arrays["faces"].astype(np.int32)
    weights = arrays["joint_weights"].astype(np.float32)
    weights /= weights.sum(axis=1, keepdims=True)
    mesh = RigMesh(
        points=arrays["points"].astype(np.float64),
        face_vertex_counts=np.full(len(faces), 3, dtype=np.int32),
        face_vertex_indices=faces.reshape(-1),
        joint_indices=arrays["joint_indices"].astype(np.int32),
        joint_weights=weights,
        name="anny",
    )
    return Rig(name="anny", skeleton=skeleton, mesh=mesh, source=source)


def load_anny_rig(path: str | Path | None = None) -> Rig:
    """The built-in Anny rig (104 bones, skinned mesh with top-4 weights)."""
    return _load(Path(path) if path is not None else ANNY_RIG_PATH)
