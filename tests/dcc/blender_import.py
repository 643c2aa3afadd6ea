"""Import a composed take into Blender and report what Blender made of it, as JSON on stdout.

Runs inside the separate Blender environment (the `bpy` wheel), never in the project's own:

    python blender_import.py ROOT.usda --frames 1,120 --npy-dir DIR

Prints one JSON object: Blender's version, the scene's frame range and rate, every armature
(bone count, its action and the action's frame range), every mesh (vertex count, modifier
types, whether a Mesh Sequence Cache drives it) and, for each mesh that an Armature or a Mesh
Sequence Cache deforms, the evaluated world-space vertex positions at each requested frame,
saved as `DIR/<mesh>_<frame>.npy` (float64, (V, 3), Blender's Z-up world, metres).

Blender ignores the stage's timeCodesPerSecond (its importer maps one time code to one scene
frame); the script sets the scene rate to it, read from the root layer's text (`.usda`).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path


def _stage_rate(root: Path) -> float | None:
    match = re.search(r"timeCodesPerSecond\s*=\s*([0-9.eE+-]+)", root.read_text(errors="replace"))
    return float(match.group(1)) if match else None


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("root")
    parser.add_argument("--frames", default="")
    parser.add_argument("--npy-dir", required=True)
    args = parser.parse_args(argv)

    import bpy
    import numpy as np

    root = Path(args.root).resolve()
    npy_dir = Path(args.npy_dir)
    npy_dir.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=str(root), set_frame_range=True, import_skeletons=True,
                                   import_subdivision=False, scale=1.0)
    scene = bpy.context.scene
    rate = _stage_rate(root)
    if rate:
        # Blender stores the rate as fps / fps_base with an integer fps.
        fps = max(1, round(rate))
        scene.render.fps = fps
        scene.render.fps_base = fps / rate
    report: dict = {
        "blender": bpy.app.version_string,
        "import_result": sorted(result),
        "scene": {
            "frame_start": scene.frame_start,
            "frame_end": scene.frame_end,
            "fps": scene.render.fps,
            "fps_base": scene.render.fps_base,
            "stage_rate": rate,
        },
        "armatures": [],
        "meshes": [],
        "points": [],
    }
    for obj in scene.objects:
        if obj.type == "ARMATURE":
            anim = obj.animation_data
            action = anim.action if anim else None
            report["armatures"].append({
                "name": obj.name,
                "bones": len(obj.data.bones),
                "bone_names": [b.name for b in obj.data.bones],
                "action": action.name if action else None,
                "action_frame_range": list(action.frame_range) if action else None,
            })
        elif obj.type == "MESH":
            modifiers = [m.type for m in obj.modifiers]
            report["meshes"].append({
                "name": obj.name,
                "vertices": len(obj.data.vertices),
                "modifiers": modifiers,
                "armature": next((m.object.name for m in obj.modifiers if m.type == "ARMATURE" and m.object), None),
                "cache_file": next((m.cache_file.filepath for m in obj.modifiers
                                    if m.type == "MESH_SEQUENCE_CACHE" and m.cache_file), None),
                "vertex_groups": len(obj.vertex_groups),
            })
        elif obj.type == "POINTCLOUD":
            report["points"].append({"name": obj.name, "points": len(obj.data.points)})

    frames = [int(f) for f in args.frames.split(",") if f.strip()]
    evaluated: dict = {}
    deformed = [m for m in report["meshes"] if {"ARMATURE", "MESH_SEQUENCE_CACHE"} & set(m["modifiers"])]
    for frame in frames:
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for info in deformed:
            obj = scene.objects[info["name"]]
            obj_eval = obj.evaluated_get(depsgraph)
            mesh = obj_eval.to_mesh()
            co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
            mesh.vertices.foreach_get("co", co)
            co = co.reshape(-1, 3)
            world = np.array(obj_eval.matrix_world, dtype=np.float64)
            co = co @ world[:3, :3].T + world[:3, 3]
            obj_eval.to_mesh_clear()
            path = npy_dir / f"{re.sub(r'[^A-Za-z0-9_]', '_', info['name'])}_{frame}.npy"
            np.save(path, co)
            evaluated.setdefault(info["name"], {})[str(frame)] = str(path)
    report["evaluated"] = evaluated
    sys.stdout.write("\nBLENDER_JSON " + json.dumps(report) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
