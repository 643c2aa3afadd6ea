"""Benchmark: the retarget stage per target rig (CMU BVH skeleton, full Anny rig, the body itself).

    python3 bench/retarget.py [--frames N] [--json]

Sources: the CMU motions of ../shared/data/bvh (131_01..03, 120 fps) put on the default body
(`bvh_to_body_motion`), standing in for the solve stage's body layer; without the shared data, a
procedural 4 s walk on the body. Each source is retargeted onto each rig with `stages.retarget.retarget`
(the same call `run()` makes) and written with `write_rig_usd`. Per rig, averaged over the takes:

    mapped      canonical joints mapped on both sides (of 24)
    dir deg     mean world-direction error of the mapped limbs vs the source, after clean-up
                (and before it, in parentheses)
    skate mm/f  foot skating (horizontal ankle motion per frame while the source's foot is planted)
                on the target before and after the clean-up, and on the source itself
    frames/s    transfer + clean-up; and including the USD layer write

A second table drives the rigs with fingers from the same motions on the 52-joint body, both hands
moving open -> fist -> point -> pinch -> open (the solve's finger poses): fingers mapped, mean and
largest world-direction error of the finger bones, and the largest roll of the knuckle line
(index base -> pinky base) against the source's.

Refused (exit 1, no numbers) when a result is implausible: a direction error over 5 degrees
before clean-up, skating that the clean-up makes worse, or a non-finite value.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED_BVH = REPO.parent / "shared" / "data" / "bvh"
TAKES = ("cmu_131_01", "cmu_131_02", "cmu_131_03")


def sources(frames: int | None):
    """(name, body motion) pairs, and where they come from."""
    from pipeline.core.body import load_body_model
    from pipeline.core.rig.smpl_from_bvh import bvh_to_body_motion

    model = load_body_model("default")
    found = [SHARED_BVH / f"{t}.bvh" for t in TAKES if (SHARED_BVH / f"{t}.bvh").is_file()]
    if found:
        motions = [(p.stem, bvh_to_body_motion(p, model)) for p in found]
        origin = "../shared/data/bvh (CMU, 120 fps) on the default body"
    else:
        motions = [("walk", _procedural_walk(model))]
        origin = "procedural walk on the default body (shared data absent)"
    if frames:
        motions = [(n, m.frames(0, frames)) for n, m in motions]
    return motions, origin


def _procedural_walk(model, seconds: float = 4.0, fps: float = 120.0):
    """A simple walk: legs swinging about the hips, the pelvis moving forward."""
    from pipeline.core.rig.motion import SkeletalMotion
    from pipeline.core.rig.quat import euler_to_unitquat, unitquat_identity
    from pipeline.core.rig.smpl_from_bvh import body_skeleton

    skeleton = body_skeleton(model)
    t = np.arange(int(seconds * fps)) / fps
    phase = 2 * np.pi * 1.0 * t
    local = unitquat_identity(len(t), 24)
    for hip, knee, sign in ((1, 4, 1.0), (2, 5, -1.0)):
        local[:, hip] = euler_to_unitquat((sign * 0.4 * np.sin(phase))[:, None], "X")
        local[:, knee] = euler_to_unitquat(np.maximum(0.0, sign * 0.6 * np.sin(phase + 1.0))[:, None], "X")
    root = skeleton.rest_positions[0] + np.stack((0 * t, 0.02 * np.cos(2 * phase), 1.2 * t), axis=1)
    return SkeletalMotion.from_skeleton(skeleton, local, root, fps)


def rigs():
    from pipeline.core.rig.rig import load_rig

    out = {"body": load_rig("body"), "anny": load_rig("anny")}
    cmu = SHARED_BVH / "cmu_131_01.bvh"
    if cmu.is_file():
        out["cmu_bvh"] = load_rig(cmu)
    return out


def measure(frames: int | None) -> dict:
    from pipeline.core.rig.transfer import direction_errors, transfer_motion
    from stages.retarget import retarget
    from usd_out.retarget import write_rig_usd

    motions, origin = sources(frames)
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rig_name, rig in rigs().items():
            rows = []
            for take, motion in motions:
                result = retarget(motion, rig)  # warm + the measured run below
                start = time.perf_counter()
                result = retarget(motion, rig)
                seconds = time.perf_counter() - start
                start = time.perf_counter()
                write_rig_usd(Path(tmp) / f"{take}_{rig_name}.usdc", rig, result.motion)
                write_seconds = time.perf_counter() - start
                raw = transfer_motion(motion, rig.skeleton, source_mapping=result.source_mapping, target_mapping=result.mapping)
                before = direction_errors(motion, result.source_mapping, raw, result.mapping)
                m = result.metrics
                rows.append({
                    "take": take,
                    "frames": motion.frame_count,
                    "mapped": m["mapped_joints"],
                    "rig_joints": m["rig_joints"],
                    "dir_deg": m["direction_error_deg"],
                    "dir_deg_before_cleanup": float(np.mean(list(before.values()))),
                    "dir_deg_max_before_cleanup": float(max(before.values())),
                    "skate_source": m["foot_skating_mm_per_frame"]["source"],
                    "skate_before": m["foot_skating_mm_per_frame"]["before"],
                    "skate_after": m["foot_skating_mm_per_frame"]["after"],
                    "frames_per_s": motion.frame_count / seconds,
                    "frames_per_s_with_usd": motion.frame_count / (seconds + write_seconds),
                })
            results[rig_name] = {
                "rows": rows,
                **{k: float(np.mean([r[k] for r in rows if r[k] is not None] or [math.nan]))
                   for k in rows[0] if k not in ("take", "rig_joints")},
                "rig_joints": rows[0]["rig_joints"],
            }
    return {"source": origin, "takes": [t for t, _ in motions], "rigs": results, "fingers": measure_fingers(motions)}


def finger_sources(motions):
    """The body motions on the 52-joint body, fingers moving through the solve's hand poses."""
    from pipeline.core.body import load_body_model
    from pipeline.core.rig.motion import SkeletalMotion
    from pipeline.core.rig.smpl_from_bvh import body_skeleton
    from stages.solve.hand_poses import with_moving_fingers

    model = load_body_model("default", hands=True)
    skeleton = body_skeleton(model)
    out = []
    for take, motion in motions:
        local = np.tile([0.0, 0.0, 0.0, 1.0], (motion.frame_count, skeleton.joint_count, 1))
        local[:, :22] = motion.local_rotations[:, :22]
        local = with_moving_fingers(model, local, ["open", "fist", "point", "pinch", "open"])
        out.append((take, SkeletalMotion.from_skeleton(skeleton, local, motion.root_translation, motion.fps)))
    return out, model


def measure_fingers(motions) -> dict:
    from pipeline.core.rig.mapping import FINGER_JOINTS
    from pipeline.core.rig.rig import body_rig, load_rig
    from pipeline.core.rig.transfer import direction_errors, knuckle_roll_errors, transfer_motion
    from stages.retarget import retarget

    sources_, model = finger_sources(motions)
    results = {}
    for rig_name, rig in {"body52": body_rig(model), "anny": load_rig("anny")}.items():
        rows = []
        for take, motion in sources_:
            result = retarget(motion, rig)
            raw = transfer_motion(motion, rig.skeleton, source_mapping=result.source_mapping, target_mapping=result.mapping)
            errors = direction_errors(motion, result.source_mapping, raw, result.mapping, only=FINGER_JOINTS)
            rows.append({
                "take": take, "fingers": result.metrics["mapped_fingers"],
                "finger_dir_deg": float(np.mean(list(errors.values()))), "finger_dir_deg_max": float(max(errors.values())),
                "knuckle_roll_deg_max": max(knuckle_roll_errors(motion, result.source_mapping, raw, result.mapping).values()),
            })
        results[rig_name] = {"rows": rows, **{k: float(np.max([r[k] for r in rows])) for k in rows[0] if k != "take"}}
    return results


def implausible(report: dict) -> list[str]:
    problems = []
    for name, r in report["rigs"].items():
        for row in r["rows"]:
            values = [v for k, v in row.items() if isinstance(v, float)]
            if not all(math.isfinite(v) for v in values):
                problems.append(f"{name}/{row['take']}: non-finite result")
            if row["dir_deg_max_before_cleanup"] > 5.0:
                problems.append(f"{name}/{row['take']}: direction error {row['dir_deg_max_before_cleanup']:.2f} deg > 5")
            if row["skate_after"] is not None and row["skate_before"] is not None and row["skate_after"] > row["skate_before"] + 1e-6:
                problems.append(f"{name}/{row['take']}: clean-up increased skating")
    for name, r in report.get("fingers", {}).items():
        if r["fingers"] != 30 or r["finger_dir_deg_max"] > 5.0 or not math.isfinite(r["knuckle_roll_deg_max"]):
            problems.append(f"{name}: fingers {r['fingers']}/30, finger direction error {r['finger_dir_deg_max']:.2f} deg")
    return problems


def table(report: dict) -> str:
    lines = [
        f"retarget benchmark: {report['source']}; takes {', '.join(report['takes'])}",
        f"{'rig':<9} {'joints':>6} {'mapped':>6} {'dir deg (before)':>17} {'skate src':>9} {'before':>7} {'after':>7} {'frames/s':>9} {'+usd':>7}",
    ]
    for name, r in report["rigs"].items():
        lines.append(
            f"{name:<9} {r['rig_joints']:>6} {r['mapped']:>6.0f} {r['dir_deg']:>8.3f} ({r['dir_deg_before_cleanup']:.1e}) "
            f"{r['skate_source']:>9.3f} {r['skate_before']:>7.3f} {r['skate_after']:>7.3f} {r['frames_per_s']:>9.0f} {r['frames_per_s_with_usd']:>7.0f}"
        )
    lines.append("skating in mm per frame of a planted foot; frames/s on this machine (one process)")
    lines.append("")
    lines.append("fingers (the same motions on the 52-joint body, hands open -> fist -> point -> pinch -> open):")
    lines.append(f"{'rig':<9} {'fingers':>7} {'dir deg mean':>12} {'max':>9} {'knuckle roll max deg':>21}")
    for name, r in report.get("fingers", {}).items():
        lines.append(f"{name:<9} {r['fingers']:>7.0f} {r['finger_dir_deg']:>12.1e} {r['finger_dir_deg_max']:>9.1e} {r['knuckle_roll_deg_max']:>21.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=None, help="only the first N frames of each take")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = parser.parse_args(argv)
    report = measure(args.frames)
    problems = implausible(report)
    if problems:
        print("refused: " + "; ".join(problems), file=sys.stderr)
        return 1
    print(json.dumps(report, indent=1) if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
