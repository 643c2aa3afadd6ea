"""Benchmark: the simulate stage's XPBD cloth vs Newton's VBD cloth solver, same garment, body, motion.

    python bench/simulate.py [--seconds 2] [--vertices 4000] [--newton-seconds 2] [--skip-newton]

Ours runs the stage's `simulate_garment` (pre-roll included) over `--seconds` of the motion at
30 fps. Newton (`pip install newton`, not a project dependency) runs in its own interpreter
(`--newton-python`, default: a venv at ~/.cache/newton-venv if present) so its Warp pin cannot
disturb the project's; it starts from our pre-rolled garment on the motion's first frame and
drives the same 1 cm-inflated collision body (skinned once per output frame, linearly
interpolated in the substeps) through the first `--newton-seconds` (it is ~20x slower), its
kernels compiled before the clock starts. The table compares both over that window, side by
side with the ratio, then ours over the whole run. Penetration and strain of both are measured
by the same code (signed distance to the whole collision body, relative edge length change).
The motion is the take `cmu_85_02` solved by the pipeline (ingest + solve with the shipped
weights; the garment on its body shape), `--take` picks another recording, `--bvh` a BVH motion
mapped onto the mean body instead.

Refuses to print a number for an implausible result (mean strain > 20 %, NaN).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO / ".." / "shared" / "data"
DEFAULT_NEWTON_PYTHON = Path.home() / ".cache" / "newton-venv" / "bin" / "python"


def _measure(frames: np.ndarray, bodies: np.ndarray, body_faces: np.ndarray, rest: np.ndarray, faces: np.ndarray, depth: float):
    """Per-frame penetration share (deeper than `depth` [m]) and mean/max |edge strain|."""
    import warp as wp

    from stages.simulate import mesh as meshops
    from stages.simulate.driver import MEASURE_DISTANCE
    from warp_kernels.collision import BodyCollider, signed_distance

    edges = meshops.unique_edges(faces)
    l0 = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    collider = BodyCollider(bodies[0], body_faces)
    pen, s_mean, s_max = [], [], []
    for x, body in zip(frames, bodies):
        collider.reset_points(body)
        d = signed_distance(collider, wp.array(x.astype(np.float32), dtype=wp.vec3), MEASURE_DISTANCE)
        pen.append(float(np.mean(d < -depth)))
        strain = np.abs(np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1) / l0 - 1)
        s_mean.append(float(strain.mean()))
        s_max.append(float(strain.max()))
    return np.array(pen), np.array(s_mean), np.array(s_max)


def solved_motion(take: Path):
    """The body motion of a recording solved by the pipeline (ingest + solve, no garment)."""
    from pipeline.app.runner import run_take
    from stages.simulate.motion import motion_from_body_layer
    from usd_out.body import read_body_layer

    with tempfile.TemporaryDirectory() as tmp:
        run_take(take, tmp, garment="none", rigs=())
        return motion_from_body_layer(read_body_layer(Path(tmp) / take.stem / "body.usdc"))


def _overrides(config, pairs: list[str]) -> dict:
    """`--set key=value` pairs as [simulate] settings of their fields' types."""
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if not hasattr(config, key) or not value:
            raise SystemExit(f"bench/simulate.py: --set {pair}: not a [simulate] key=value")
        kind = type(getattr(config, key))
        out[key] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
    return out


def run_ours(args):
    import dataclasses

    from pipeline.core.body import load_body_model
    from pipeline.core.config import load_config, REPO_CONFIG_PATH
    from stages.simulate import motion_from_bvh, resolve_garment, simulate_garment
    from stages.simulate.driver import ClothSimulation
    from stages.simulate.motion import BodySkinner

    config = load_config(REPO_CONFIG_PATH).simulate
    cache = config.garment_cache if args.garment_cache is None else args.garment_cache
    config = dataclasses.replace(config, garment_vertices=args.vertices, garment_cache=cache, **_overrides(config, args.set))
    model = load_body_model("default")
    if args.bvh:
        motion, betas = motion_from_bvh(args.bvh, model, seconds=args.seconds), None
    else:
        motion = solved_motion(Path(args.take))
        betas = motion.betas  # the garment on the take's body, as the stage builds it
    folder = Path(cache).expanduser() if cache.strip() else None
    before = set(folder.glob("*.npz")) if folder is not None and folder.is_dir() else set()
    started = time.perf_counter()
    garment = resolve_garment("tshirt", model, betas, config)  # as the stage does: cached when it can be
    seconds = time.perf_counter() - started
    after = set(folder.glob("*.npz")) if folder is not None and folder.is_dir() else set()
    garment_source = f"{'built' if folder is None or after - before else 'read from the cache'} in {seconds:.2f} s"
    animation = simulate_garment(garment, model, motion, config, duration=args.seconds)
    skinner = BodySkinner(model, motion.betas, config.body_inflation, exclude_hands=config.collision_exclude_hands)
    # the collision body as the stage's solver sees it (inflation shrunk where a limb meets the
    # trunk): Newton collides with the same surfaces and both are measured against them
    deflate = ClothSimulation(garment, skinner, config).deflate_contacts
    bodies = np.stack([deflate(skinner.pose(*motion.sample(k / config.output_fps))) for k in range(animation.frame_count)])
    return config, garment, garment_source, skinner, bodies, animation


def newton_worker(inp: str, out: str) -> None:
    """Runs under Newton's interpreter: VBD cloth on the given garment and body frames."""
    import warp as wp

    import newton

    wp.config.quiet = True
    data = np.load(inp)
    rest, faces, start = data["rest"], data["faces"], data["start"]
    bodies, body_faces = data["bodies"], data["body_faces"]
    fps, substeps, iterations = float(data["fps"]), int(data["substeps"]), int(data["iterations"])
    builder = newton.ModelBuilder(up_axis=newton.Axis.Y)
    builder.add_cloth_mesh(
        pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
        vertices=[wp.vec3(*p) for p in rest], indices=faces.ravel().tolist(), density=float(data["density"]),
        tri_ke=float(data["tri_ke"]), tri_ka=float(data["tri_ke"]), tri_kd=1.0e-5, edge_ke=float(data["edge_ke"]),
        edge_kd=1.0e-6, particle_radius=float(data["thickness"]),
    )
    body_mesh = newton.Mesh(bodies[0], body_faces.ravel(), compute_inertia=False, is_solid=False)
    cfg = builder.default_shape_cfg.copy()
    cfg.mu = float(data["friction"])
    builder.add_shape_mesh(-1, mesh=body_mesh, cfg=cfg)
    builder.color(include_bending=True)
    model = builder.finalize(device="cpu")
    model.soft_contact_ke = 1.0e4
    model.soft_contact_kd = 1.0e-2
    model.soft_contact_mu = float(data["friction"])
    model.soft_contact_margin = 0.01
    solver = newton.solvers.SolverVBD(model, iterations=iterations)
    state0, state1, control = model.state(), model.state(), model.control()
    state0.particle_q.assign(start.astype(np.float32))
    pipeline = newton.CollisionPipeline(model)
    contacts = pipeline.contacts()
    wp_mesh = body_mesh.mesh
    a_arr = wp.array(bodies[0].astype(np.float32), dtype=wp.vec3, device="cpu")
    b_arr = wp.array(bodies[0].astype(np.float32), dtype=wp.vec3, device="cpu")
    frames = [start.astype(np.float32)]
    dt = 1.0 / fps / substeps
    # compile Newton's kernels before the clock starts: one step on scratch states
    warm0, warm1 = model.state(), model.state()
    warm0.particle_q.assign(start.astype(np.float32))
    warm0.clear_forces()
    pipeline.collide(warm0, contacts)
    solver.step(warm0, warm1, control, contacts, dt)
    started = time.perf_counter()
    for k in range(1, len(bodies)):
        a_np, b_np = bodies[k - 1].astype(np.float32), bodies[k].astype(np.float32)
        for s in range(substeps):
            alpha = (s + 1) / substeps
            wp_mesh.points.assign(a_np * (1 - alpha) + b_np * alpha)
            wp_mesh.refit()
            state0.clear_forces()
            pipeline.collide(state0, contacts)
            solver.step(state0, state1, control, contacts, dt)
            state0, state1 = state1, state0
        frames.append(state0.particle_q.numpy().copy())
    seconds = time.perf_counter() - started
    np.savez(out, frames=np.stack(frames), seconds=seconds)
    del a_arr, b_arr


def run_newton(args, config, garment, skinner, bodies, animation):
    python = Path(args.newton_python)
    if not python.is_file():
        return None, f"no Newton interpreter at {python} (python -m venv ~/.cache/newton-venv && ~/.cache/newton-venv/bin/pip install newton)"
    count = min(len(bodies), int(round(args.newton_seconds * config.output_fps)) + 1)
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            inp, rest=garment.vertices, faces=garment.faces, start=animation.points[0], bodies=bodies[:count],
            body_faces=skinner.faces, fps=config.output_fps, substeps=args.newton_substeps,
            iterations=args.newton_iterations, density=config.areal_density, tri_ke=args.newton_tri_ke,
            edge_ke=args.newton_edge_ke, thickness=config.thickness, friction=config.friction,
        )
        cmd = [str(python), str(Path(__file__).resolve()), "--newton-worker", str(inp), str(out)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.newton_timeout,
                                  env=dict(os.environ, PYTHONPATH=""))
        except subprocess.TimeoutExpired:
            return None, f"Newton run stopped after --newton-timeout {args.newton_timeout:g} s"
        if proc.returncode != 0:
            tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
            return None, f"Newton run failed: {tail}"
        result = np.load(out)
        return (result["frames"], float(result["seconds"])), None


def _row(name, ms, measured):
    pen, s_mean, s_max = measured
    if not np.isfinite(s_mean).all() or s_mean.mean() > 0.2:
        return f"{name:44s} implausible result (mean strain {s_mean.mean() * 100:.1f} %, or NaN): no numbers"
    return (f"{name:44s} {ms:9.1f} {pen.mean() * 100:11.3f} {pen.max() * 100:11.3f} {s_mean.mean() * 100:13.2f} "
            f"{s_max.max() * 100:12.1f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="motion simulated by ours [s]")
    parser.add_argument("--vertices", type=int, default=4000)
    parser.add_argument("--take", default=str(SHARED / "c3d" / "cmu_85_02.c3d"),
                        help="recording whose solved body motion drives both (default: cmu_85_02)")
    parser.add_argument("--bvh", default=None, help="a BVH motion mapped onto the body instead of --take")
    parser.add_argument("--garment-cache", default=None, help="garment cache folder (default: simulate.garment_cache; '' = none)")
    parser.add_argument("--newton-python", default=str(DEFAULT_NEWTON_PYTHON))
    parser.add_argument("--newton-seconds", type=float, default=2.0, help="motion simulated by both for the comparison [s] (the issue's 2 s)")
    parser.add_argument("--newton-substeps", type=int, default=10)
    parser.add_argument("--newton-iterations", type=int, default=10)
    parser.add_argument("--newton-tri-ke", type=float, default=1.0e4)
    parser.add_argument("--newton-edge-ke", type=float, default=1.0e-2)
    parser.add_argument("--newton-timeout", type=float, default=900, help="Newton's run is stopped after this [s]")
    parser.add_argument("--skip-newton", action="store_true")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a [simulate] setting for ours, e.g. --set contact_strain_sweeps=16 (repeatable)")
    parser.add_argument("--newton-worker", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.newton_worker:
        newton_worker(*args.newton_worker)
        return 0
    sys.path.insert(0, str(REPO))
    source = Path(args.bvh or args.take)
    if not source.is_file():
        print(f"bench/simulate.py: needs {source} (../shared/data)", file=sys.stderr)
        return 2
    config, garment, garment_source, skinner, bodies, animation = run_ours(args)
    m = animation.metrics
    step_ms = np.asarray(m["step_ms"])
    measure = lambda frames: _measure(frames, bodies[: len(frames)], skinner.faces, garment.vertices, garment.faces,
                                      config.penetration_depth)
    if args.set:
        print("ours with " + ", ".join(args.set))
    print(f"T-shirt {garment.vertex_count} vertices ({garment_source}), {source.stem} "
          f"at {config.output_fps:g} fps, CPU, 1 cm-inflated body, penetration = deeper than "
          f"{config.penetration_depth * 1000:.0f} mm")
    header = f"{'solver':44s} {'ms/frame':>9s} {'pen. mean %':>11s} {'pen. peak %':>11s} {'strain mean %':>13s} {'strain max %':>12s}"
    note = ""
    if not args.skip_newton:
        newton_result, note = run_newton(args, config, garment, skinner, bodies, animation)
        if newton_result is not None:
            frames, seconds = newton_result
            count = len(frames)
            ours = measure(animation.points[:count])
            newton = measure(frames)
            ours_ms = float(step_ms[1:count].mean()) if count > 1 else 0.0
            newton_ms = 1000.0 * seconds / max(count - 1, 1)
            print(f"\nfirst {(count - 1) / config.output_fps:g} s ({count} frames), same start, body and motion:")
            print(header)
            print(_row("ours (XPBD, warp_kernels)", ours_ms, ours))
            print(_row(f"Newton VBD ({args.newton_substeps} substeps x {args.newton_iterations} it)", newton_ms, newton))
            pairs = [(newton_ms, ours_ms), (newton[0].mean(), ours[0].mean()), (newton[0].max(), ours[0].max()),
                     (newton[1].mean(), ours[1].mean()), (newton[2].max(), ours[2].max())]
            ratio = [f"{a / b:.1f}x" if b > 0 else ("1.0x" if a == 0 else "inf") for a, b in pairs]
            print(f"{'Newton / ours':44s} {ratio[0]:>9s} {ratio[1]:>11s} {ratio[2]:>11s} {ratio[3]:>13s} {ratio[4]:>12s}")
    print(f"\nours over {args.seconds:g} s ({animation.frame_count} frames):")
    print(header)
    print(_row("ours (XPBD, warp_kernels)", m["ms_per_frame"], measure(animation.points)))
    if note:
        print(f"Newton: {note}")
    print(f"ours: {m['ms_per_frame_total']:.1f} ms per frame with posing the body and the metrics; "
          f"after pre-roll {m['after_preroll_penetration_share'] * 100:.3f} % penetrating; "
          f"{m['substeps_mean']:.1f} substeps per frame; pre-roll {m['preroll_seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
