"""`pipeline train TAKES... [--synthetic N] --marker-set SET --out weights.pt`: train solver weights.

Unsupervised: the takes' marker data only (C3D/TRC/TSV files, or markers layers), optionally mixed with
synthetic bodies (`--synthetic N` frames, poses from `--bvh` motions and from the joint limits).
Progress shows the loss terms; a checkpoint `OUT.ckpt` is written as it goes and `--resume`
continues from it; the same `--seed` gives the same weights. Use the weights with
`--set solve.weights=OUT` (or `[solve] weights` in pipeline.toml).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from pipeline.core.config import Config
from pipeline.core.errors import EXIT_OK, InputError

__all__ = ["register"]


def _int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative step counts, got {text!r}")
    return values


def _float_list(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or min(values) < 0 or max(values) >= 1:
        raise argparse.ArgumentTypeError(f"drop rates must be in [0, 1), got {text!r}")
    return values


def _loss_weights(items: list[str]) -> dict[str, float]:
    """`--loss-weight TERM=X` options -> {term: weight} (InputError naming a bad one)."""
    from stages.solve.model import LOSS_TERMS

    weights = {}
    for text in items:
        name, sep, value = text.partition("=")
        try:
            weight = float(value) if sep and name in LOSS_TERMS else None
        except ValueError:
            weight = None
        if weight is None or not weight >= 0:
            raise InputError(f"--loss-weight {text!r}: expected TERM=X, X >= 0, TERM one of {', '.join(LOSS_TERMS)}")
        weights[name] = weight
    return weights


def register(subparsers: Any, add_common_options) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train DeepMurf solver weights on takes (unsupervised) and/or synthetic bodies",
        description="Train DeepMurf solver weights from marker data alone: your takes (C3D, TRC, TSV or markers "
        "layers), optionally mixed with synthetic bodies. Writes OUT and a resumable checkpoint OUT.ckpt.",
    )
    parser.add_argument("takes", nargs="*", metavar="TAKE", help="takes to train on (.c3d, .trc, .tsv, markers.usdc)")
    parser.add_argument("--synthetic", type=int, default=0, metavar="N", help="synthetic frames to mix in (default 0)")
    parser.add_argument("--marker-set", default="superset", metavar="SET", help="labels the network reads: superset (default) | cmu41 | pig39 | mosh")
    parser.add_argument("--out", required=True, metavar="PATH", help="weights file to write")
    parser.add_argument("--bvh", nargs="*", default=[], metavar="BVH", help="BVH motions for synthetic poses (held-out motions refused)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT.ckpt if it exists")
    parser.add_argument("--steps", type=_int_list, default=(3000, 1500), metavar="S0,S1,..", help="steps per cascade stage (default 3000,1500)")
    parser.add_argument("--batch-size", type=int, default=256, metavar="N", help="frames per step (default 256)")
    parser.add_argument("--width", type=int, default=256, metavar="N", help="hidden units per layer (default 256)")
    parser.add_argument("--real-share", type=float, default=0.5, metavar="X", help="share of each batch from the takes (default 0.5)")
    parser.add_argument("--taus", type=_float_list, default=(0.0, 0.1, 0.3), metavar="T,..", help="marker drop rates, one per batch at random")
    parser.add_argument("--threads", type=int, default=1, metavar="N", help="torch CPU threads (default 1: on 2 shared cores one thread trains faster)")
    parser.add_argument("--augment-poses", action="store_true",
                        help="mirror BVH poses left-right half the time and add joint rotation noise")
    parser.add_argument("--pose-noise", type=float, default=None, metavar="RAD",
                        help="with --augment-poses: joint rotation noise, standard deviation per axis [rad] (default 0.15)")
    parser.add_argument("--placement-radius-mm", type=float, default=None, metavar="MM",
                        help="synthetic markers anywhere within MM of their layout spot (default: on the layout's patch)")
    parser.add_argument("--loss-weight", action="append", default=[], metavar="TERM=X",
                        help="override a loss weight lambda (dae, beta, phi, joints, surface, unpose); repeatable")
    parser.add_argument("--pose-takes", nargs="*", default=[], metavar="TAKE",
                        help="takes to solve (the [solve] settings) for more synthetic poses, at 30 fps")
    add_common_options(parser)
    parser.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace, config: Config) -> int:
    from tqdm import tqdm

    from stages.solve.recipe import TrainRequest, train_weights
    from stages.solve.synthetic import POSE_NOISE

    if args.synthetic < 0:
        raise InputError(f"--synthetic {args.synthetic}: must be >= 0")
    if args.batch_size < 1 or args.width < 8 or args.threads < 1:
        raise InputError("--batch-size, --width and --threads must be positive (width >= 8)")
    if args.pose_noise is not None and not (args.augment_poses and 0.0 <= args.pose_noise < 1.0):
        raise InputError(f"--pose-noise {args.pose_noise}: needs --augment-poses and a value in [0, 1) rad")
    if args.placement_radius_mm is not None and not 0.0 < args.placement_radius_mm <= 100.0:
        raise InputError(f"--placement-radius-mm {args.placement_radius_mm}: must be in (0, 100] mm")
    if not 0.0 <= args.real_share <= 1.0:
        raise InputError(f"--real-share {args.real_share}: must be in [0, 1]")
    request = TrainRequest(
        takes=args.takes, synthetic=args.synthetic, marker_set=args.marker_set, out=args.out, bvh=args.bvh,
        seed=args.seed, resume=args.resume, stage_steps=args.steps, batch_size=args.batch_size, width=args.width,
        real_share=args.real_share, taus=args.taus, threads=args.threads, augment_poses=args.augment_poses,
        pose_takes=args.pose_takes, pose_noise=POSE_NOISE if args.pose_noise is None else args.pose_noise,
        placement_radius=None if args.placement_radius_mm is None else args.placement_radius_mm / 1000.0, loss_overrides=_loss_weights(args.loss_weight),
    )  # fmt: skip
    log = (lambda _msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    bar = tqdm(total=sum(args.steps), desc="train", unit="step", file=sys.stderr, disable=True if args.quiet else None, dynamic_ncols=True)

    def on_step(row: dict[str, float], trainer) -> None:
        done = sum(trainer.config.stage_steps[: trainer.progress.stage]) + trainer.progress.step
        bar.n = done
        if trainer.progress.step % 10 == 0 or done == bar.total:
            terms = " ".join(f"{k}={row[k]:.4f}" for k in ("dae", "beta", "phi", "joints", "surface", "unpose"))
            bar.set_postfix_str(f"stage {trainer.progress.stage} {terms}")
        bar.refresh()

    try:
        summary = train_weights(request, on_step=on_step, log=log, config=config)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(summary, indent=1, default=str))
    elif not args.quiet:
        final = summary["final_losses"]
        print(f"wrote {summary['out']} ({summary['seconds']:.0f} s); final losses: " + ", ".join(f"{k} {v:.4f}" for k, v in final.items()))
    return EXIT_OK
