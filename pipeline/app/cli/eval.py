"""`pipeline eval`: the solver measured against the DeepMurf paper and on the real takes.

Prints (1) the synthetic protocol on held-out motions (Sec. 4.2: random shapes, markers on their
patches 8-10 mm off the skin, 67 markers of the MoSh vocabulary) for the weights in use: Table 1
and Table 2 rows (J_in, J_out, T_out in mm, tau = 0, 0.1, 0.3, 0.5, Psi_0 alone and with Psi_1,
with `--refine N`) beside the paper's numbers; with `--ablations STEPS` it also trains the
ablation variants (no preprocessing, no L_unpose, no attention, hard assignment, without L_J /
L_phi / L_beta, 256 samples) for STEPS steps each and adds their rows; (2) the same motions as
takes (`stages.solve.synthetic_takes`: one random body and fixed marker spots per take, the
default solve, feed-forward and refined: J_out, T_out and where dropped markers are put back);
(3) the real-take residual table (median and 95th percentile marker residual in mm, feed-forward
and refined).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pipeline.core.config import Config
from pipeline.core.errors import EXIT_OK, InputError
from pipeline.core.paths import SHARED_DATA_DIR

__all__ = ["register"]

_SHARED = SHARED_DATA_DIR
DEFAULT_TAKES = ("cmu_85_02", "cmu_85_12", "pig_tennis_serve", "pig_tennis_serve_gaps")


def register(subparsers: Any, add_common_options) -> None:
    parser = subparsers.add_parser(
        "eval",
        help="measure the solver: the DeepMurf paper's tables on synthetic data, residuals on real takes",
        description="Evaluate solver weights on the paper's synthetic protocol (held-out motions) beside the "
        "paper's Table 1/2 numbers, and on real takes (marker residuals).",
    )
    parser.add_argument("takes", nargs="*", metavar="TAKE", help=f"real takes (default: {', '.join(DEFAULT_TAKES)} from ../shared/data/c3d)")
    parser.add_argument("--weights", metavar="PATH", help="weights to evaluate (default: [solve] weights)")
    parser.add_argument("--frames", type=int, default=512, metavar="N", help="synthetic evaluation frames (default 512)")
    parser.add_argument("--take-frames", type=int, default=300, metavar="N",
                        help="frames of each synthetic take (60 fps; default 300; 0 = no synthetic-take table)")
    parser.add_argument("--refine", type=int, default=300, metavar="N", help="refinement steps for the refined rows (default 300; 0 = none)")
    parser.add_argument("--bvh", nargs="+", metavar="BVH", help="held-out motions for synthetic poses: files, folders, globs "
                        "(default: the held-out subjects' motions in ../shared/data/bvh and bvh/cmu)")
    parser.add_argument("--ablations", type=int, default=0, metavar="STEPS", help="also train and evaluate the ablation variants, STEPS steps each")
    parser.add_argument("--no-synthetic", action="store_true", help="skip the synthetic tables")
    parser.add_argument("--no-real", action="store_true", help="skip the real-take table")
    add_common_options(parser)
    parser.set_defaults(handler=_handle)


def _fmt(value, width: int = 6) -> str:
    return "-".center(width) if value is None else f"{value:{width}.1f}"


def _held_out_motions(items: list[str] | None) -> list[Path]:
    """The motions of the synthetic rows: `--bvh` as given, or every held-out subject's motion
    in ../shared/data/bvh and bvh/cmu (InputError when there is none)."""
    from pipeline.core.rig.corpus import expand_motion_paths
    from stages.solve.synthetic import held_out_reason

    if items:
        return expand_motion_paths(items)
    folders = [f for f in (_SHARED / "bvh", _SHARED / "bvh" / "cmu") if f.is_dir()]
    found = [p for p in expand_motion_paths(folders) if held_out_reason(p)] if folders else []
    if not found:
        raise InputError(f"{_SHARED / 'bvh'}: no held-out BVH motions there (give --bvh)")
    return found


def _handle(args: argparse.Namespace, config: Config) -> int:
    from pipeline.core.rig.corpus import motion_name, motion_subject
    from stages.solve.report import real_take_rows, synthetic_rows, synthetic_take_rows

    if args.weights:
        config = config.replace("solve", weights=args.weights)
    if args.frames < 1 or args.refine < 0 or args.ablations < 0 or args.take_frames < 0:
        raise InputError("--frames must be >= 1, --refine, --ablations and --take-frames >= 0")
    log = (lambda _m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    out: dict[str, Any] = {}
    if not args.no_synthetic:
        motions = _held_out_motions(args.bvh)
        rows = synthetic_rows(config, motions, frames=args.frames, refine_steps=args.refine, ablation_steps=args.ablations, log=log)
        out["synthetic"] = rows
        out["synthetic_motions"] = [motion_name(p) for p in motions]
        if not args.json:
            subjects = sorted({motion_subject(p) or "?" for p in motions})
            print(f"Synthetic protocol (held-out subjects {', '.join(subjects)}: {len(motions)} motions, {args.frames} frames, "
                  f"mosh67 markers, weights {rows[0]['weights']}), mm; paper in brackets")
            print(f"{'setting':68s} {'tau':>4s} {'DAE':>6s} {'J_in':>6s} {'J_out':>6s} {'T_out':>6s}   paper: DAE J_in J_out T_out")
            for r in rows:
                paper = r.get("paper")
                ptxt = "" if paper is None else "   [" + " ".join(_fmt(v).strip() for v in paper) + "]"
                print(f"{r['setting']:68s} {r['tau']:4.1f} {_fmt(r['dae'])} {_fmt(r['j_in'])} {_fmt(r['j_out'])} {_fmt(r['t_out'])}{ptxt}")
        takes = synthetic_take_rows(config, motions, refine_steps=args.refine, frames=args.take_frames, log=log) if args.take_frames else None
        out["synthetic_takes"] = takes
        if takes is not None and not args.json:
            print()
            print(f"Synthetic takes (each held-out motion as a take: one random body, fixed marker spots, {takes['fps']:.0f} fps, "
                  f"mosh67 markers dropped at tau; the default solve, weights {takes['weights']}), mm")
            print(f"{'setting':40s} {'tau':>4s} {'frames':>6s} {'J_out':>6s} {'T_out':>6s} {'recovered':>9s}")
            for r in takes["rows"]:
                print(f"{r['setting']:40s} {r['tau']:4.1f} {r['frames']:6d} {_fmt(r['j_out'])} {_fmt(r['t_out'])} {_fmt(r['recovered']):>9s}")
            print("(recovered: a dropped marker's fitted position on the solved body vs where it was: the missing-marker "
                  "recovery of a take; the DAE column above is the network's own, on single frames with fresh marker spots)")
    if not args.no_real:
        takes = [Path(t) for t in args.takes] or [_SHARED / "c3d" / f"{n}.c3d" for n in DEFAULT_TAKES]
        missing = [str(t) for t in takes if not t.exists()]
        if missing:
            raise InputError(f"{missing[0]}: take not found")
        rows = real_take_rows(config, takes, refine_steps=args.refine, log=log)
        out["real"] = rows
        if not args.json:
            print()
            print("Real takes: marker residual (observed marker -> its attached point on the body + skin offset), mm")
            print(f"{'take':24s} {'set':6s} {'frames':>6s} {'align':>5s} {'refine':>6s} {'median':>7s} {'p95':>7s} {'skin':>5s} {'skin95':>6s} "
                  f"{'floor5':>6s} {'spot':>5s} {'at':6s} {'knee':>5s} {'shake':>5s} {'sh99':>5s} {'ms/frame':>8s} {'flagged':>7s}  trained on  weights; excluded")
            for r in rows:
                q = r["quality"]
                excluded = ", ".join(f"{k} {v:.0f}" for k, v in r["excluded"].items())
                print(f"{r['take']:24s} {r['marker_set']:6s} {r['frames']:6d} {r['align_passes']:5d} {r['refine_steps']:6d} {r['median']:7.2f} {r['p95']:7.2f} "
                      f"{q['skin_median_mm']:5.1f} {q['skin_p95_mm']:6.1f} {_fmt(q['floor_p05_mm'])} {q['spot_max_mm']:5.0f} {q['spot_worst'] or '':6s} "
                      f"{_fmt(q.get('knee_centre_mm'), 5)} {q['shake_median']:5.2f} {q['shake_p99']:5.2f} "
                      f"{r['ms_per_frame']:8.2f} {r['flagged']:7d}  {'yes' if r['trained_on'] else 'no ':10s}  {r['weights']}{'; ' + excluded if excluded else ''}")
            print("(align 0 = the network alone; align N = feed-forward with N closed-form alignment passes)")
            print("(skin / skin95: observed markers' distance from the skin, median / p95, mm (a marker on its base: 9.5); "
                  "floor5: the body's lowest point, 5th percentile over frames, mm above y = 0 (-: the take's feet do not "
                  "stand on y = 0); spot / at: the largest per-marker median distance of a fitted marker from its layout spot, "
                  "mm, and that marker; knee: how far the subject's knee turns from the body's knee joint "
                  "(the shank markers' circle seen from the solved thigh), mm (-: the knees bend too little); shake / sh99: fitted / observed second "
                  "difference, median / p99; excluded: bad markers left out, median distance to their spot in mm)")
            print("(MoSh++ on a real 67-marker take: median 5.85 mm, p95 13.3 mm, ~2.5 s per frame)")
    if args.json:
        print(json.dumps(out, indent=1, default=str))
    return EXIT_OK
