"""Build the shipped Anny rig asset from the `anny` package: `python -m pipeline.core.rig.build_anny_rig`.

Takes Anny's default model (mean adult phenotype, its 104-bone rig and detailed mesh, rest pose),
converts it to our frame (Anny is Z-up, -Y forward: (x, y, z) -> (x, z, -y)), puts the soles at
y = 0, keeps the K largest skin weights per vertex (renormalised) and writes a compressed float32
.npz (~1 MB). Needs the optional `anny` package (pip install mocap-pipeline[build]).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pipeline.core.atomic import atomic_path
from .anny_rig import ANNY_RIG_PATH
from .quat import rotmat_to_unitquat

__all__ = ["build_anny_rig_arrays", "main"]

# Anny's frame -> ours, for row vectors: p_ours = p_anny @ _TO_OURS.T
_TO_OURS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def build_anny_rig_arrays(influence_count: int = 4) -> dict[str, np.ndarray]:
    """The rig's arrays, computed with `anny.Anny()` (about a minute without its cache)."""
    try:
        import anny
        import torch
    except ImportError as err:  # pragma: no cover - build-time only
        raise SystemExit(f"building the Anny rig needs the anny package ({err}); pip install 'mocap-pipeline[build]'")

    model = anny.Anny()
    with torch.no_grad():
        out = model.forward()
    rest_vertices = out["rest_vertices"][0].double().numpy()
    heads = out["rest_bone_heads"][0].double().numpy()
    poses = out["rest_bone_poses"][0].double().numpy()
    labels = [str(n) for n in model.bone_labels]
    parents = np.array([int(p) for p in model.bone_parents], dtype=np.int64)
    parents[0] = -1
    faces = model.get_triangular_faces().numpy().astype(np.int64)
    weights = model.vertex_bone_weights.double().numpy()
    indices = model.vertex_bone_indices.numpy().astype(np.int64)

    C = _TO_OURS
    points = rest_vertices @ C.T
    joints = heads @ C.T
    floor = points[:, 1].min()
    points[:, 1] -= floor
    joints[:, 1] -= floor
    orientations = rotmat_to_unitquat(C @ poses[:, :3, :3] @ C.T)

    # Top-K influences per vertex, renormalised.
    order = np.argsort(-weights, axis=1)[:, :influence_count]
    top_w = np.take_along_axis(weights, order, axis=1)
    top_j = np.take_along_axis(indices, order, axis=1)
    top_w /= top_w.sum(axis=1, keepdims=True)
    top_j = np.where(top_w > 0, top_j, 0)

    # Leaf bones get a tip along their parent's bone (toes, finger tips, head, eyes).
    end_offsets = np.full((len(labels), 3), np.nan)
    has_child = np.zeros(len(labels), dtype=bool)
    has_child[parents[1:]] = True
    for j in np.flatnonzero(~has_child):
        bone = joints[j] - joints[parents[j]]
        length = np.linalg.norm(bone)
        end_offsets[j] = bone / length * max(0.6 * length, 0.01) if length > 0 else (0.0, 0.01, 0.0)

    return {
        "joint_names": np.array(labels),
        "parents": parents.astype(np.int32),
        "rest_positions": joints.astype(np.float32),
        "rest_orientations": orientations.astype(np.float32),
        "end_offsets": end_offsets.astype(np.float32),
        "points": points.astype(np.float32),
        "faces": faces.astype(np.int32),
        "joint_indices": top_j.astype(np.int16),
        "joint_weights": top_w.astype(np.float32),
        "source": np.array(f"anny {getattr(anny, '__version__', '?')}: Anny() mean phenotype, rest pose, top-{influence_count} weights"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.core.rig.build_anny_rig", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ANNY_RIG_PATH, help="output .npz (default: the shipped asset)")
    parser.add_argument("--influences", type=int, default=4, help="skin influences kept per vertex")
    args = parser.parse_args(argv)
    arrays = build_anny_rig_arrays(args.influences)
    with atomic_path(args.out) as tmp:
        with tmp.open("wb") as fh:
            np.savez_compressed(fh, **arrays)
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size:.2f} MB): {len(arrays['joint_names'])} bones, "
          f"{len(arrays['points'])} vertices, {len(arrays['faces'])} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
