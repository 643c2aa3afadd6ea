"""`pipeline body export`: write the body model, shaped and posed, as a mesh file to look at."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.core.config import Config
from pipeline.core.errors import InputError


def _parse_floats(text: str, what: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.replace(",", " ").split()], dtype=np.float64)
    except ValueError:
        raise InputError(f"{what} {text!r}: expected numbers separated by commas or spaces") from None


def _parse_pose(items: list[str], joint_names: tuple[str, ...]) -> np.ndarray:
    """`JOINT=rx,ry,rz` (axis-angle in degrees, repeatable) -> (J, 3) radians."""
    rotvecs = np.zeros((len(joint_names), 3))
    for item in items:
        joint, _, values = item.partition("=")
        if joint not in joint_names:
            raise InputError(f"--pose {item!r}: unknown joint {joint!r}; joints: {', '.join(joint_names)}")
        vec = _parse_floats(values, f"--pose {joint}")
        if vec.shape != (3,):
            raise InputError(f"--pose {item!r}: expected three angles rx,ry,rz in degrees")
        rotvecs[joint_names.index(joint)] = np.radians(vec)
    return rotvecs


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Wavefront OBJ, written atomically (metres, Y-up)."""
    from pipeline.core.atomic import atomic_path

    with atomic_path(path) as tmp, tmp.open("w") as fh:
        fh.write("# pipeline body export (metres, Y-up)\n")
        np.savetxt(fh, vertices, fmt="v %.6f %.6f %.6f")
        np.savetxt(fh, faces + 1, fmt="f %d %d %d")


def handle(args, config: Config) -> int:
    from pipeline.core.body import load_body_model
    from pipeline.core.body.forward import pose_body, rotvec_to_rotmat

    model = load_body_model(args.body_model or config.body.model)
    betas = np.zeros(model.shape_count)
    if args.betas:
        given = _parse_floats(args.betas, "--betas")
        if len(given) > model.shape_count:
            raise InputError(f"--betas: {len(given)} values but the body has {model.shape_count} shape components")
        betas[: len(given)] = given
    rotmats = rotvec_to_rotmat(_parse_pose(args.pose, model.joint_names))[None]
    vertices, joints = pose_body(model, betas[None], rotmats)
    out = Path(args.out)
    if out.suffix.lower() != ".obj":
        raise InputError(f"{out}: only .obj output is supported")
    if not out.parent.exists() and str(out.parent):
        raise InputError(f"{out}: folder {out.parent} does not exist")
    write_obj(out, vertices[0], model.faces)
    summary = {"out": str(out), "vertices": model.vertex_count, "stature_m": model.stature(betas), "betas": betas.tolist()}
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(f"wrote {out}: {model.vertex_count} vertices, stature {summary['stature_m']:.3f} m")
    return 0


def register(subparsers, add_common_options) -> None:
    parser = subparsers.add_parser("body", help="the body model: export a shaped, posed mesh")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    export = actions.add_parser("export", help="write a shaped/posed body mesh (.obj)")
    export.add_argument("--betas", default="", help="shape coefficients, e.g. '1.5,-0.5' (missing = 0)")
    export.add_argument("--pose", action="append", default=[], metavar="JOINT=RX,RY,RZ",
                        help="axis-angle rotation of one joint in degrees (repeatable)")
    export.add_argument("--body-model", default="", metavar="PATH", help="a user SMPL/SMPL-H file instead of [body] model")
    export.add_argument("--out", required=True, help="output .obj")
    add_common_options(export)
    export.set_defaults(handler=handle)
