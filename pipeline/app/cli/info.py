"""`pipeline info`: versions, the active body model and the marker sets."""

from __future__ import annotations

import json
import platform
from importlib import metadata

from pipeline.core.config import Config

_PACKAGES = ("mocap-pipeline", "numpy", "torch", "warp-lang", "usd-core", "trimesh", "ezc3d", "distributed")


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def collect(config: Config) -> dict:
    from pipeline.core.body import load_body_model
    from pipeline.core.markers.layout import load_layout
    from pipeline.core.markers.vocabulary import MARKER_SET_NAMES

    model = load_body_model(config.body.model)
    marker_sets = {}
    for name in MARKER_SET_NAMES:
        layout = load_layout(name, body_name=model.name if model.name == "default" else "default")
        marker_sets[name] = {"markers": layout.marker_count, "surface_model_type": layout.surface_model_type}
    return {
        "versions": {"python": platform.python_version(), **{p: _version(p) for p in _PACKAGES}},
        "body_model": {
            "name": model.name,
            "source": model.source,
            "vertices": model.vertex_count,
            "faces": int(model.faces.shape[0]),
            "joints": model.joint_count,
            "shape_components": model.shape_count,
            "pose_correctives": model.has_posedirs,
            "stature_m": round(model.stature(), 4),
        },
        "marker_sets": marker_sets,
    }


def handle(args, config: Config) -> int:
    info = collect(config)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    body = info["body_model"]
    print("versions:  " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    print(f"body model: {body['name']} - {body['vertices']} vertices, {body['joints']} joints, "
          f"{body['shape_components']} shape components, stature {body['stature_m']:.3f} m")
    print(f"            source: {body['source']}")
    print("marker sets: " + ", ".join(f"{k} ({v['markers']})" for k, v in info["marker_sets"].items()))
    return 0


def register(subparsers, add_common_options) -> None:
    parser = subparsers.add_parser("info", help="versions, body model and marker sets")
    add_common_options(parser)
    parser.set_defaults(handler=handle)
