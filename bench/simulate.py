"""Benchmark: the simulate stage's XPBD cloth vs Newton's VBD cloth solver, same garment, body, motion.

    python bench/simulate.py [--seconds 2] [--vertices 4000] [--newton-python PATH]

Both solvers start from the same state (our pre-rolled garment on the motion's first frame) and
drive the same 1 cm-inflated collision body (skinned once per output frame, linearly interpolated
in the substeps) through `--seconds` of motion at 30 fps. Penetration and strain of both are
measured by the same code (signed distance to the collision body, relative edge length change).
Newton (`pip install newton`, not a project dependency) runs in its own interpreter
(`--newton-python`, default: a venv at ~/.cache/newton-venv if present) so its Warp pin cannot
disturb the project's. The motion is the CMU BVH take `cmu_131_01` mapped onto the body (a solved
cmu_85_02 body layer replaces it once the solve stage ships weights): `--bvh` picks another.

Refuses to print a number for an implausible result (mean strain > 20 %, NaN).
"""

from __future__ import annotations

import argparse
import json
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
    from warp_kernels.collision import BodyCollider, signed_distance

    edges = meshops.unique_edges(faces)
    l0 = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    collider = BodyCollider(bodies[0], body_faces)
    pen, s_mean, s_max = [], [], []
    for x, body in zip(frames, bodies):
        collider.reset_points(body)
        d = signed_distance(collider, wp.array(x.astype(np.float32), dtype=wp.vec3), 0.05)
        pen.append(float(np.mean(d < -depth)))
        strain = np.abs(np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1) / l0 - 1)
        s_mean.append(float(strain.mean()))
        s_max.append(float(strain.max()))
    return np.array(pen), np.array(s_mean), np.array(s_max)


def run_ours(args):
    import dataclasses

    from pipeline.body import load_body_model
    from pipeline.config import load_config, REPO_CONFIG_PATH
    from stages.simulate import build_builtin_garment, motion_from_bvh, simulate_garment
    from stages.simulate.motion import BodySkinner

    config = load_config(REPO_CONFIG_PATH).simulate
    config = dataclasses.replace(config, garment_vertices=args.vertices)
    model = load_body_model("default")
    garment = build_builtin_garment("tshirt", model, vertex_count=args.vertices)
    motion = motion_from_bvh(args.bvh, model, seconds=args.seconds)
    animation = simulate_garment(garment, model, motion, config)
    skinner = BodySkinner(model, motion.betas, config.body_inflation, exclude_hands=config.collision_exclude_hands)
    bodies = np.stack([skinner.pose(*motion.sample(k / config.output_fps)) for k in range(animation.frame_count)])
    return config, garment, skinner, bodies, animation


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
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            inp, rest=garment.vertices, faces=garment.faces, start=animation.points[0], bodies=bodies,
            body_faces=skinner.faces, fps=config.output_fps, substeps=args.newton_substeps,
            iterations=args.newton_iterations, density=config.areal_density, tri_ke=args.newton_tri_ke,
            edge_ke=args.newton_edge_ke, thickness=config.thickness, friction=config.friction,
        )
        cmd = [str(python), str(Path(__file__).resolve()), "--newton-worker", str(inp), str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.newton_timeout, env=dict(os.environ, PYTHONPATH=""))
        if proc.returncode != 0:
            tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
            return None, f"Newton run failed: {tail}"
        result = np.load(out)
        return (result["frames"], float(result["seconds"])), None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--vertices", type=int, default=4000)
    parser.add_argument("--bvh", default=str(SHARED / "bvh" / "cmu_131_01.bvh"))
    parser.add_argument("--newton-python", default=str(DEFAULT_NEWTON_PYTHON))
    parser.add_argument("--newton-substeps", type=int, default=10)
    parser.add_argument("--newton-iterations", type=int, default=10)
    parser.add_argument("--newton-tri-ke", type=float, default=1.0e4)
    parser.add_argument("--newton-edge-ke", type=float, default=1.0e-2)
    parser.add_argument("--newton-timeout", type=float, default=1800)
    parser.add_argument("--skip-newton", action="store_true")
    parser.add_argument("--newton-worker", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.newton_worker:
        newton_worker(*args.newton_worker)
        return 0
    sys.path.insert(0, str(REPO))
    if not Path(args.bvh).is_file():
        print(f"bench/simulate.py: needs {args.bvh} (../shared/data)", file=sys.stderr)
        return 2
    config, garment, skinner, bodies, animation = run_ours(args)
    rows = []
    pen, s_mean, s_max = _measure(animation.points, bodies, skinner.faces, garment.vertices, garment.faces, config.penetration_depth)
    rows.append(("ours (XPBD, warp_kernels)", animation.metrics["ms_per_frame"], pen, s_mean, s_max, ""))
    note = ""
    if not args.skip_newton:
        newton_result, note = run_newton(args, config, garment, skinner, bodies, animation)
        if newton_result is not None:
            frames, seconds = newton_result
            n_pen, n_mean, n_max = _measure(frames, bodies, skinner.faces, garment.vertices, garment.faces, config.penetration_depth)
            ms = 1000.0 * seconds / max(len(frames) - 1, 1)
            rows.append((f"Newton VBD ({args.newton_substeps} substeps x {args.newton_iterations} it)", ms, n_pen, n_mean, n_max, ""))
    print(f"T-shirt {garment.vertex_count} vertices, {animation.frame_count} frames at {config.output_fps:g} fps "
          f"({args.seconds:g} s of {Path(args.bvh).stem}), CPU, 1 cm-inflated body, penetration = deeper than "
          f"{config.penetration_depth * 1000:.0f} mm")
    print(f"{'solver':42s} {'ms/frame':>9s} {'pen. mean %':>11s} {'pen. peak %':>11s} {'strain mean %':>13s} {'strain max %':>12s}")
    for name, ms, p, sm, sx, _ in rows:
        if not np.isfinite(sm).all() or sm.mean() > 0.2:
            print(f"{name:42s} implausible result (mean strain {sm.mean() * 100:.1f} %, or NaN): no numbers")
            continue
        print(f"{name:42s} {ms:9.1f} {p.mean() * 100:11.3f} {p.max() * 100:11.3f} {sm.mean() * 100:13.2f} {sx.max() * 100:12.1f}")
    if len(rows) == 2:
        print(f"speed-up: {rows[1][1] / rows[0][1]:.1f}x")
    if note:
        print(f"Newton: {note}")
    print(f"after pre-roll: {animation.metrics['after_preroll_penetration_share'] * 100:.3f} % penetrating; "
          f"substeps per frame (ours): {animation.metrics['substeps_mean']:.1f}; pre-roll {animation.metrics['preroll_seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
