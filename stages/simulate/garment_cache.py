"""On-disk cache of built-in garments: generating one takes seconds, reading it back milliseconds.

One `.npz` file per key. The key covers everything the result depends on: the garment name and
build options (vertex count, ease, clearance, remesh rounds), the shape coefficients rounded to
`BETA_DECIMALS` (the garment is then built for the rounded betas, so a cached file never depends
on which take built it first), a digest of the body model's arrays, and a digest of the source of
the code that builds garments. Files are written to a temporary name in the cache folder and
renamed into place (atomic on POSIX and Windows): concurrent workers building the same garment
each write a complete file and the last rename wins; readers never see half a file. A file that
cannot be read, or whose stored key differs, is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.paths import REPO_ROOT

__all__ = ["BETA_DECIMALS", "DEFAULT_CACHE_DIR", "rounded_betas", "garment_cache_key", "load_cached_garment", "store_garment"]

BETA_DECIMALS = 3
"""Shape coefficients are rounded to this many decimals for the key (a 0.001 change of a beta
moves the skin by well under a millimetre)."""

DEFAULT_CACHE_DIR = Path("~/.cache/mocap-pipeline/garments")
"""Where `pipeline.toml` puts the cache by default (`simulate.garment_cache`)."""

_FORMAT = 1
"""Bumped when the file layout changes."""

_CODE_MODULES = ("stages/simulate/garments.py", "stages/simulate/mesh.py", "stages/simulate/remesh.py",
                 "stages/simulate/garment_cache.py", "warp_kernels/collision.py", "warp_kernels/self_collision.py",
                 "pipeline/core/body/model.py", "pipeline/core/normals.py")
"""Source files whose text is part of the key (paths from the repository root)."""


@lru_cache(maxsize=1)
def _code_digest() -> str:
    root = REPO_ROOT
    h = hashlib.blake2b(digest_size=8)
    for relative in _CODE_MODULES:
        path = root / relative
        h.update(relative.encode())
        h.update(path.read_bytes() if path.is_file() else b"absent")
    return h.hexdigest()


def _model_digest(model: BodyModel) -> str:
    h = hashlib.blake2b(digest_size=8)
    for name in ("v_template", "shapedirs", "J_regressor", "weights", "faces", "parents"):
        a = np.ascontiguousarray(getattr(model, name))
        h.update(f"{name}{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def rounded_betas(betas: np.ndarray | None) -> np.ndarray | None:
    """The betas the cache keys on and builds with (None stays None: the mean shape)."""
    if betas is None:
        return None
    betas = np.round(np.asarray(betas, np.float64), BETA_DECIMALS) + 0.0  # + 0.0: no -0.0 in the key
    return None if not np.any(betas) else betas


def garment_cache_key(name: str, model: BodyModel, betas: np.ndarray | None, **options) -> str:
    """The file stem for a garment: readable prefix, then a digest of the whole key."""
    betas = rounded_betas(betas)
    key = {
        "format": _FORMAT,
        "name": name,
        "options": {k: (round(float(v), 9) if isinstance(v, float) else v) for k, v in sorted(options.items())},
        "betas": [] if betas is None else [float(b) for b in betas],
        "model": _model_digest(model),
        "code": _code_digest(),
    }
    digest = hashlib.blake2b(json.dumps(key, sort_keys=True).encode(), digest_size=12).hexdigest()
    count = options.get("vertex_count", "")
    return f"{name}-{count}-{digest}"


def load_cached_garment(folder: str | Path, key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (N, 3) float64 [m], faces (T, 3) int64) stored under `key`, or None."""
    path = Path(folder).expanduser() / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            vertices = np.asarray(data["vertices"], np.float64)
            faces = np.asarray(data["faces"], np.int64)
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):  # absent, half-written, foreign
        return None
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        return None
    if len(faces) == 0 or faces.min() < 0 or faces.max() >= len(vertices) or not np.isfinite(vertices).all():
        return None
    return vertices, faces


def store_garment(folder: str | Path, key: str, vertices: np.ndarray, faces: np.ndarray) -> Path | None:
    """Write the garment under `key` atomically; returns the path, or None when the folder is not
    writable (the cache is an optimisation: the caller goes on with the built garment)."""
    folder = Path(folder).expanduser()
    path = folder / f"{key}.npz"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "wb") as out:
                np.savez(out, key=np.array(key), vertices=np.asarray(vertices, np.float64),
                         faces=np.asarray(faces, np.int64))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        return None
    return path
