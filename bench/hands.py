"""Benchmark: the hand solve, feed-forward (the finger network) against the hand fit.

    python bench/hands.py [--frames 240] [--json] [--quiet]

Synthetic takes on the 52-joint body (its own skinning, 1.5 mm marker noise): the right hand's
fingers through the grasp synergies and, held out from them, finger poses drawn fresh from the
joint ranges (`hand_network.sample_finger_poses` with another seed), smoothed over time, while
the wrist turns; marker sets `glove` (13) and `paper8` (8). For each: the finger network alone
(wrist frame from the back of the hand, or the true wrist for paper8, which has no back-of-hand
markers), the network refined by the hand fit, and the fit alone from straight fingers (the
baseline). Hand joint error (the 15 finger joints and the wrist, mm), hand vertex error (every
vertex the hand's joints skin most, mm), marker residual and frames per second, in one run.

Missing markers (the paper's DAE case): the glove's held-out take with a share tau of its marker
samples dropped at random (0.1, 0.3, 0.5), solved by the network + fit; where the solve puts the
dropped markers back (their fitted positions against the true ones) beside the hand joint error.

The body (`--body`): the demo hands take (walk, both hands open -> fist -> point -> pinch) run
end to end twice, with its glove markers (the 52-joint solve) and without them (the 24-joint
solve of its cmu41 markers): the body's vertex error against the truth away from the hands
(T_out over the vertices the hands' joints do not skin most) and over every vertex.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from _common import progress_printer  # noqa: E402


def _take(model, layout, frames: int, poses: str, seed: int):
    from stages.solve.hand_network import sample_finger_poses
    from stages.solve.hand_poses import hand_motion, synthetic_hand_take
    from stages.solve.hands import HandChain

    chain = HandChain.of(model, "R")
    if poses == "synergies":
        fingers = hand_motion(chain, ["open", "fist", "point", "pinch", "flat", "open"], frames)
    else:  # held out: fresh random poses, a key every 20 frames, cosine blended
        keys = sample_finger_poses(chain, frames // 20 + 2, np.random.default_rng(seed + 1000))
        u = np.arange(frames) / 20.0
        k = u.astype(int)
        w = 0.5 - 0.5 * np.cos(np.pi * (u - k))
        fingers = (1 - w)[:, None, None] * keys[k] + w[:, None, None] * keys[k + 1]
    take = synthetic_hand_take(model, layout, "R", fingers, noise_m=0.0015, rng=np.random.default_rng(seed))
    return take.markers, take.vertices, take.joints, (take.wrist_rotation, take.wrist_position), take.chain


def _errors(model, chain, fit_fingers, fit_wrist, vertices_true, joints_true):
    from pipeline.core.body.forward import pose_body, rotvec_to_rotmat

    F = fit_fingers.shape[0]
    rotations = np.tile(np.eye(3), (F, model.joint_count, 1, 1))
    rotations[:, chain.joints[1:]] = rotvec_to_rotmat(fit_fingers)
    # the wrist's world rotation: all its ancestors are at rest here
    rotations[:, chain.joints[0]] = fit_wrist[0]
    rest = model.rest_joints()
    trans = fit_wrist[1] - rest[chain.joints[0]]
    vertices, joints = pose_body(model, np.zeros(10), rotations, trans)
    hand = np.isin(model.weights.argmax(1), chain.joints)
    joint_error = np.linalg.norm(joints[:, chain.joints] - joints_true[:, chain.joints], axis=-1) * 1000.0
    vertex_error = np.linalg.norm(vertices[:, hand] - vertices_true[:, hand], axis=-1) * 1000.0
    return joint_error, vertex_error


def run(frames: int, say) -> list[dict]:
    from pipeline.core.body import load_body_model
    from pipeline.core.markers.hands import load_hand_layout
    from stages.solve.hand_network import predict_fingers
    from stages.solve.hands import hand_rig, solve_hand, wrist_start

    model = load_body_model("default", hands=True)
    rows = []
    for set_name in ("glove", "paper8"):
        layout = load_hand_layout(set_name, "R")
        for poses, seed in (("synergies", 1), ("held out", 2)):
            markers, vertices, joints, true_wrist, chain = _take(model, layout, frames, poses, seed)
            valid = np.ones(markers.shape[:2], bool)
            if set_name == "glove":
                spots, weights = hand_rig(model, layout, chain)
                wrist = wrist_start(chain, spots, weights, markers, valid)
            else:
                wrist = true_wrist  # no back-of-hand markers: the body solve gives the wrist
            say(f"{set_name} / {poses}: network")
            predict_fingers(markers[:8], valid[:8], layout.labels, "R", wrist[0][:8], wrist[1][:8])  # load once
            started = time.perf_counter()
            fingers = predict_fingers(markers, valid, layout.labels, "R", wrist[0], wrist[1], batch=256)
            network_s = time.perf_counter() - started
            results = {"network": (fingers, wrist, network_s)}
            for name, start, steps in (("network + fit", fingers, 200), ("fit alone (baseline)", None, 400)):
                say(f"{set_name} / {poses}: {name}")
                started = time.perf_counter()
                fit = solve_hand(markers, valid, layout, model, "R", steps=steps, wrist=wrist, fit_wrist_rotation=True,
                                 fit_wrist_position=set_name == "glove", fit_scale=False, fingers=start)
                results[name] = (fit.finger_rotvec, (fit.wrist_rotation, fit.wrist_position), time.perf_counter() - started)
            for name, (f_rot, f_wrist, seconds) in results.items():
                je, ve = _errors(model, chain, f_rot, f_wrist, vertices, joints)
                rows.append({"set": set_name, "poses": poses, "method": name, "joint_median_mm": float(np.median(je)),
                             "joint_p95_mm": float(np.percentile(je, 95)), "vertex_median_mm": float(np.median(ve)),
                             "vertex_p95_mm": float(np.percentile(ve, 95)), "frames_per_s": frames / seconds})
    return rows


def missing_rows(frames: int, say) -> list[dict]:
    """The glove's held-out take with markers dropped at tau: hand joints and dropped markers put back."""
    from pipeline.core.body import load_body_model
    from pipeline.core.markers.hands import load_hand_layout
    from stages.solve.hand_network import predict_fingers
    from stages.solve.hands import hand_rig, solve_hand, wrist_start

    model = load_body_model("default", hands=True)
    layout = load_hand_layout("glove", "R")
    markers, vertices, joints, _, chain = _take(model, layout, frames, "held out", 2)
    spots, weights = hand_rig(model, layout, chain)
    rows = []
    for tau in (0.1, 0.3, 0.5):
        say(f"glove / held out / tau {tau}")
        valid = np.random.default_rng(7).random(markers.shape[:2]) >= tau
        wrist = wrist_start(chain, spots, weights, markers, valid)
        fingers = predict_fingers(markers, valid, layout.labels, "R", wrist[0], wrist[1], batch=256)
        fit = solve_hand(markers, valid, layout, model, "R", steps=200, wrist=wrist, fit_wrist_rotation=True,
                         fit_wrist_position=True, fit_scale=False, fingers=fingers)
        je, _ = _errors(model, chain, fit.finger_rotvec, (fit.wrist_rotation, fit.wrist_position), vertices, joints)
        back = np.linalg.norm(fit.fitted - markers, axis=-1)[~valid] * 1000.0
        rows.append({"tau": tau, "dropped": int((~valid).sum()), "joint_median_mm": float(np.median(je)),
                     "joint_p95_mm": float(np.percentile(je, 95)), "put_back_median_mm": float(np.median(back)),
                     "put_back_p95_mm": float(np.percentile(back, 95))})
    return rows


def body_rows(say) -> list[dict]:
    """The demo hands take with and without its glove markers: the body's vertex error."""
    import tempfile

    from pipeline.app.demo import make_demo, write_c3d
    from pipeline.app.runner import run_take
    from pipeline.core.body import load_body_model
    from pipeline.core.body.forward import pose_body
    from pipeline.core.config import load_config
    from pipeline.core.markers.hands import hand_label
    from pipeline.core.rig.quat import unitquat_to_rotmat
    from stages.solve.hands import HandChain
    from usd_out.body import read_body_layer

    hands_model = load_body_model("default", hands=True)
    demo = make_demo(hands=True)
    truth, _ = pose_body(hands_model, demo.betas, unitquat_to_rotmat(demo.local_rotations), demo.translation)
    hand_joints = np.concatenate([HandChain.of(hands_model, s).joints for s in "LR"])
    away = ~np.isin(hands_model.weights.argmax(1), hand_joints)
    config = load_config(None)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        body_only = [k for k, label in enumerate(demo.labels) if hand_label(label) is None]
        for name, stem, columns in (("with the glove (52 joints)", "glove", list(range(len(demo.labels)))),
                                    ("body markers only (24 joints)", "body", body_only)):
            say(f"demo hands take: {name}")
            source = write_c3d(Path(tmp) / f"{stem}.c3d", demo.markers[:, columns], tuple(demo.labels[k] for k in columns), demo.fps)
            run_take(source, tmp, config, garment="none", report=False)
            layer = read_body_layer(Path(tmp) / source.stem / "body.usdc", markers=False, hands=True)
            model = layer.load_model()
            fitted, _ = pose_body(model, layer.betas, unitquat_to_rotmat(layer.local_rotations), layer.translation)
            error = np.linalg.norm(fitted - truth, axis=-1) * 1000.0
            rows.append({"solve": name, "joints": len(layer.joint_names), "body_t_out_mm": float(error[:, away].mean()),
                         "all_t_out_mm": float(error.mean()), "hands_t_out_mm": float(error[:, ~away].mean())})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--body", action="store_true", help="also run the demo hands take end to end with and without its glove")
    args = parser.parse_args(argv)

    say = progress_printer(args)

    rows = run(args.frames, say)
    missing = missing_rows(args.frames, say)
    body = body_rows(say) if args.body else []
    if args.json:
        print(json.dumps({"hands": rows, "missing": missing, "body": body}))
        return 0
    print(f"\n{'set':<8}{'poses':<11}{'method':<22}{'joint med/p95 mm':>18}{'vertex med/p95 mm':>19}{'frames/s':>10}")
    for r in rows:
        print(f"{r['set']:<8}{r['poses']:<11}{r['method']:<22}{r['joint_median_mm']:>9.1f} /{r['joint_p95_mm']:>6.1f}"
              f"{r['vertex_median_mm']:>10.1f} /{r['vertex_p95_mm']:>6.1f}{r['frames_per_s']:>10.0f}")
    base = {(r["set"], r["poses"]): r for r in rows if r["method"].startswith("fit alone")}
    print("\nspeed-up of the network over the fit alone: " + ", ".join(
        f"{s}/{p} {r['frames_per_s'] / base[(s, p)]['frames_per_s']:.0f}x" for r in rows if r["method"] == "network"
        for s, p in [(r["set"], r["poses"])]))
    print("targets: hand joints <= 10 mm and hand vertices <= 12 mm feed-forward (<= 5 refined); >= 1,000 frames/s at batch 256")
    print(f"\nmissing glove markers (held-out poses, network + fit):\n{'tau':<6}{'dropped':>8}{'joint med/p95 mm':>18}{'put back med/p95 mm':>21}")
    for r in missing:
        print(f"{r['tau']:<6}{r['dropped']:>8}{r['joint_median_mm']:>9.1f} /{r['joint_p95_mm']:>6.1f}"
              f"{r['put_back_median_mm']:>12.1f} /{r['put_back_p95_mm']:>6.1f}")
    if body:
        print(f"\nthe demo hands take end to end, vertex error against the truth (T_out, mm):\n"
              f"{'solve':<32}{'joints':>7}{'body':>8}{'hands':>8}{'all':>8}")
        for r in body:
            print(f"{r['solve']:<32}{r['joints']:>7}{r['body_t_out_mm']:>8.2f}{r['hands_t_out_mm']:>8.2f}{r['all_t_out_mm']:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
