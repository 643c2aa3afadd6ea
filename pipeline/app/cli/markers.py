"""`pipeline markers show|export|import`: the marker sets and user layouts."""

from __future__ import annotations

import json
from pathlib import Path


from pipeline.core.config import Config


def _rows(layout, model) -> list[dict]:
    positions = layout.marker_positions(model.v_template, model.rest_normals)
    return [
        {"label": label, "patch_vertices": int(len(patch)), "position_m": [round(float(v), 4) for v in pos],
         "distance_from_skin_m": float(dist)}
        for label, patch, pos, dist in zip(layout.labels, layout.patches, positions, layout.distance_from_skin)
    ]


def handle_show(args, config: Config) -> int:
    from pipeline.core.body import load_body_model
    from pipeline.core.markers.layout import load_layout, read_layout_file

    model = load_body_model(config.body.model)
    layout = read_layout_file(args.name, vertex_count=model.vertex_count) if Path(args.name).suffix == ".json" \
        else load_layout(args.name, body_name=model.name)
    rows = _rows(layout, model)
    if args.json:
        print(json.dumps({"name": layout.name, "markers": rows}, indent=1))
        return 0
    print(f"{layout.name}: {layout.marker_count} markers on the {model.name} body (rest pose, metres, Y-up)")
    print(f"{'label':10s} {'patch':>5s} {'x':>8s} {'y':>8s} {'z':>8s}")
    for row in rows:
        x, y, z = row["position_m"]
        print(f"{row['label']:10s} {row['patch_vertices']:5d} {x:8.3f} {y:8.3f} {z:8.3f}")
    return 0


def handle_export(args, config: Config) -> int:
    from pipeline.core.markers.layout import load_layout, write_layout_file

    path = write_layout_file(load_layout(args.name), args.out)
    if not args.quiet:
        print(f"wrote {path}")
    return 0


def handle_import(args, config: Config) -> int:
    """Check a user layout against the active body; optionally write a normalised copy."""
    from pipeline.core.body import load_body_model
    from pipeline.core.markers.layout import read_layout_file, write_layout_file
    from pipeline.core.markers.vocabulary import normalise_label

    model = load_body_model(config.body.model)
    layout = read_layout_file(args.file, vertex_count=model.vertex_count)
    known = [l for l in layout.labels if normalise_label(l)]
    summary = {"file": str(args.file), "markers": layout.marker_count, "labels": list(known),
               "patch_sizes": [int(len(p)) for p in layout.patches]}
    if args.out:
        write_layout_file(layout, args.out)
        summary["out"] = str(args.out)
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(f"{args.file}: {layout.marker_count} markers, patches of "
              f"{min(summary['patch_sizes'])}-{max(summary['patch_sizes'])} vertices, valid for the {model.name} body")
    return 0


def register(subparsers, add_common_options) -> None:
    parser = subparsers.add_parser("markers", help="marker sets: show, export, import user layouts")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser("show", help="labels, patch sizes and rest positions of a set")
    show.add_argument("name", help="cmu41 | pig39 | mosh | superset, or a layout .json")
    add_common_options(show)
    show.set_defaults(handler=handle_show)
    export = actions.add_parser("export", help="write a shipped set as moshpp-format JSON")
    export.add_argument("name")
    export.add_argument("--out", required=True)
    add_common_options(export)
    export.set_defaults(handler=handle_export)
    imp = actions.add_parser("import", help="validate a user layout (moshpp JSON) against the body")
    imp.add_argument("file")
    imp.add_argument("--out", default="", help="write a normalised copy here")
    add_common_options(imp)
    imp.set_defaults(handler=handle_import)
