"""The cloth driver: pre-roll, recording at the output rate, metrics, blow-up detection.

Timeline of `simulate_garment`:
1. (user garments only) fitting: the collision body grows out of its bones into the rest pose
   while the cloth, without gravity, is pushed outside it;
2. settle: the garment drapes on the static rest pose for `settle_time`;
3. the body and garment are moved rigidly to the first frame's root transform, then the other
   joints blend from the rest pose into the first frame over `blend_time`, which is then held
   for `hold_time`;
4. recording: one output frame every 1 / output_fps seconds of the motion, with substeps chosen
   from the body's speed near the garment. Frame 0 is the state at the end of the pre-roll.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import warp as wp

from pipeline.core.body import BodyModel
from pipeline.core.config import SimulateConfig
from pipeline.core.rig.quat import unitquat_nlerp

from . import mesh as meshops
from .garments import Garment
from .motion import BodySkinner, DrivingMotion

__all__ = ["SimulatedGarment", "SimulationError", "ClothSimulation", "Step", "simulate_garment", "timeline",
           "output_times", "total_damping"]

GRAVITY = (0.0, -9.81, 0.0)

MEASURE_DISTANCE = 0.1
"""How far [m] the metrics look for the body surface around a garment vertex (beyond the
collision's own query distance, so vertices deep inside count)."""

BLOWUP_EDGE_SHARE = 0.005
"""A frame with more than this share of edges stretched beyond `blowup_strain` is a blow-up
(unless it is a local pinch, see `ClothSimulation.check`)."""

DEFLATE_FACING = -0.5
"""`deflate_contacts` looks at limb and trunk vertices whose normals' cosine is below this (facing
each other: an arm on the torso), not at the seams between the parts or a rest-pose armpit."""

SUBSTEP_REACH = 0.05
"""Metres around the garment's bounding box within which a moving body vertex counts towards the
substep count (besides the vertices within 12 cm of the rest garment)."""

NO_STRETCH_LIMIT = 1.0e3
"""A stretch limit no edge reaches: `limit_strain` then only keeps edges from shortening."""

PINCH_EDGE_SHARE = 0.05
"""More than this share of the edges stretched beyond `blowup_strain` is a blow-up, pinched or not."""


def total_damping(config: SimulateConfig) -> float:
    """Velocity damping [1/s] of the cloth: its internal damping plus the air drag over its areal
    density."""
    return float(config.damping + config.air_drag / config.areal_density)


class SimulationError(RuntimeError):
    """The cloth simulation became invalid (NaN, blow-up); the message names frame and cause."""


def _body_frame_penetration(sim: ClothSimulation, skinner, motion, times: np.ndarray, points: np.ndarray,
                            depth: float) -> np.ndarray:
    """(B,) share of garment vertices more than `depth` inside the body's skin at each of the
    body's own frames over the recorded span, the garment linearly interpolated between its
    samples (K, N, 3) at `times` (K,): what a DCC shows between the samples.

    The skin is the collision body less its inflation: a vertex is counted when it is deeper than
    inflation + depth inside the (undeflated) inflated body, so no per-frame contact deflation is
    needed (10 ms a frame). Runs after the recording: it moves the simulation's body and cloth."""
    body_times = np.arange(motion.frame_count) / motion.fps
    body_times = body_times[body_times <= times[-1] + 1e-9]
    threshold = -(sim.config.body_inflation + depth)
    shares = np.empty(len(body_times))
    for b, t in enumerate(body_times):
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, max(len(times) - 2, 0)))
        span = times[k + 1] - times[k] if len(times) > 1 else 1.0
        w = float(np.clip((t - times[k]) / span, 0.0, 1.0)) if len(times) > 1 else 0.0
        garment = points[k] if w == 0.0 else (1.0 - w) * points[k] + w * points[min(k + 1, len(points) - 1)]
        rotations, trans = motion.sample(float(t))
        sim.collider.reset_points(skinner.pose(rotations, trans))
        sim.set_positions(garment)
        shares[b] = float(np.mean(sim.signed_distance() < threshold))
    return shares


@dataclass(frozen=True, eq=False)
class SimulatedGarment:
    """The simulated garment: its rest mesh, the points of every output frame and the run's metrics.

    Attributes:
        garment: the garment (its rest shape and faces).
        points: (K, N, 3) float32 vertex positions per output frame [m].
        fps: output rate [Hz]; frame k is at time start_time + times[k] [s].
        start_time: time [s] of frame 0 (the motion's first frame).
        times: (K,) seconds of each frame after frame 0: k / fps, and the motion's last instant
            as the last frame when the output grid does not land on it (the garment covers the
            whole take, not only up to the last multiple of 1 / fps).
        metrics: per-frame lists (penetration_share, strain_mean, strain_max, speed_max) and
            summary values; see `simulate_garment`.
    """

    garment: Garment
    points: np.ndarray
    fps: float
    start_time: float = 0.0
    metrics: dict = field(default_factory=dict)
    times: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.times is None:
            object.__setattr__(self, "times", np.arange(self.points.shape[0]) / self.fps)

    @property
    def frame_count(self) -> int:
        return int(self.points.shape[0])
class ClothSimulation:
    """One garment on one collision body: the Warp state and the substep loop."""

    def __init__(self, garment: Garment, skinner: BodySkinner, config: SimulateConfig):
        from warp_kernels.cloth import ClothSolverData
        from warp_kernels.collision import BodyCollider, ContactPlanes

        self.config = config
        self.garment = garment
        self.skinner = skinner
        masses = config.areal_density * meshops.vertex_areas(garment.vertices, garment.faces)
        self.edges = meshops.unique_edges(garment.faces)
        self.data = ClothSolverData(
            garment.vertices, garment.faces, masses, self.edges, meshops.bending_pairs(garment.faces),
            stretch_compliance=config.stretch_compliance, bend_compliance=config.bend_compliance,
            shear_compliance=config.shear_compliance,
        )
        n = garment.vertex_count
        self.x = wp.array(garment.vertices.astype(np.float32), dtype=wp.vec3)
        self.x_prev = wp.zeros(n, dtype=wp.vec3)
        self.x_tmp = wp.zeros(n, dtype=wp.vec3)
        self.v = wp.zeros(n, dtype=wp.vec3)
        self.rest = wp.array(garment.vertices.astype(np.float32), dtype=wp.vec3)
        # trunk and limbs apart, so cloth under an arm switches between them without a BVH query
        self.collider = BodyCollider(skinner.rest, skinner.faces, parts=skinner.limb_faces().astype(np.int64))
        self._body_a = wp.zeros(skinner.rest.shape[0], dtype=wp.vec3)
        self._body_b = wp.zeros(skinner.rest.shape[0], dtype=wp.vec3)
        self._normals_a = wp.zeros(skinner.rest.shape[0], dtype=wp.vec3)
        self._normals_b = wp.zeros(skinner.rest.shape[0], dtype=wp.vec3)
        self._distance = wp.zeros(n, dtype=float)
        self._face = wp.full(n, wp.vec2i(-1, -1), dtype=wp.vec2i)  # closest trunk / limb face, last BVH query
        self._query_age = math.inf  # substeps since that query
        self._planes = ContactPlanes(n)  # contact half-spaces of the last collision
        self._grid = None
        if config.self_collision:
            self._grid = wp.HashGrid(64, 64, 64)
        # Body vertices that can touch the garment decide the substep count.
        from scipy.spatial import cKDTree

        near = cKDTree(garment.vertices).query(skinner.rest, distance_upper_bound=0.12)[0]
        self.near_garment = np.isfinite(near)
        self._collidable = np.zeros(skinner.rest.shape[0], dtype=bool)  # vertices of collision faces
        self._collidable[skinner.faces.ravel()] = True
        # body vertices of the limbs (the majority of their faces is limb), for `deflate_contacts`
        limb = skinner.limb_faces().astype(np.float64)
        votes = np.zeros(skinner.rest.shape[0])
        counts = np.zeros(skinner.rest.shape[0])
        np.add.at(votes, skinner.faces.ravel(), np.repeat(limb, 3))
        np.add.at(counts, skinner.faces.ravel(), 1.0)
        self._limb_vertex = votes > 0.5 * np.maximum(counts, 1)
        self.deflated_share = 0.0  # share of the near-garment body vertices deflated last pose
        self.substeps_taken = 0
        self.gravity = GRAVITY
        # strain limiting (config.max_stretch) is off while a user garment is fitted, so a garment
        # too small for the body still shows as torn there
        self.limit_strain = True
        self.pinch_time = 0.0  # seconds the cloth has been torn at a pinch, consecutive checks
        self.pinch_frames = 0  # checks that tolerated a pinch
        self.pinch_torn_share = 0.0  # share of edges torn at a pinch at the last check

    # --- state
    def positions(self) -> np.ndarray:
        return self.x.numpy()

    def set_positions(self, points: np.ndarray) -> None:
        self.x.assign(np.asarray(points, np.float32))

    def transform_cloth(self, R: np.ndarray, t: np.ndarray) -> None:
        """Move the cloth rigidly: x -> R x + t (velocities rotate with it)."""
        x = self.positions().astype(np.float64) @ R.T + t
        v = self.v.numpy().astype(np.float64) @ R.T
        self.x.assign(x.astype(np.float32))
        self.v.assign(v.astype(np.float32))

    def set_body(self, points: np.ndarray) -> None:
        """Teleport the body (M, 3) [m] with zero velocity."""
        points = self.deflate_contacts(points)
        self.collider.reset_points(points)
        self._body_b.assign(np.asarray(points, np.float32))
        wp.copy(self._normals_b, self.collider.normals)
        self._query_age = math.inf

    def deflate_contacts(self, points: np.ndarray) -> np.ndarray:
        """The collision body (M, 3) [m] with its inflation shrunk where a limb and the trunk come
        closer than twice the inflation (arm on the torso, wrist on the hip): there each side keeps
        at most half the skin gap, so the inflated surfaces meet instead of overlapping (cloth in
        an overlap is inside both parts, and pushing it out of one pushes it into the other)."""
        inflation = self.config.body_inflation
        if not self.config.deflate_contacts or inflation <= 0:
            return points
        from scipy.spatial import cKDTree

        from pipeline.core.normals import vertex_normals

        points = np.asarray(points, np.float64)
        normals = vertex_normals(points, self.skinner.faces)
        skin = points - inflation * normals
        limbs = np.nonzero(self._limb_vertex & self.near_garment)[0]
        trunk = np.nonzero(~self._limb_vertex & self.near_garment)[0]
        if len(limbs) == 0 or len(trunk) == 0:
            return points
        gap = np.full(points.shape[0], np.inf)
        reach = 2.0 * inflation + 0.02
        for a, b in ((limbs, trunk), (trunk, limbs)):
            dist, idx = cKDTree(skin[b]).query(skin[a], k=4, distance_upper_bound=reach)
            found = np.isfinite(dist)
            other = b[np.minimum(idx, len(b) - 1)]
            g = np.einsum("vkc,vkc->vk", skin[a][:, None] - skin[other], normals[other])
            facing = np.einsum("vc,vkc->vk", normals[a], normals[other]) < DEFLATE_FACING  # no seam
            g = np.where(found & facing, g, np.inf)
            gap[a] = np.minimum(gap[a], g.min(axis=1))
        thin = gap < 2.0 * inflation
        self.deflated_share = float(np.mean(thin[self.near_garment]))
        if not thin.any():
            return points
        out = points.copy()
        keep = np.clip(gap[thin] / 2.0, 0.0, inflation)
        out[thin] = skin[thin] + keep[:, None] * normals[thin]
        return out

    # --- stepping
    def step_state(self, step: Step) -> None:
        """Gravity and the strain limits as `step` has them."""
        self.gravity = GRAVITY if step.gravity else (0.0, 0.0, 0.0)
        self.limit_strain = step.limit_strain

    def apply(self, step: Step) -> int:
        """Apply one timeline `Step`; returns the substeps it took (0 for no "advance")."""
        self.step_state(step)
        if step.kind == "body":
            self.set_body(step.body)
        elif step.kind == "rigid":
            self.transform_cloth(step.R, step.t)
        elif step.kind == "fitted":
            self.v.zero_()
        elif step.kind == "advance":
            return self.advance(step.body, step.duration, substeps=step.substeps)
        return 0

    def advance(self, body_target: np.ndarray, duration: float, *, substeps: int | None = None,
                step: Callable[[float], None] | None = None, deflated: bool = False) -> int:
        """Move the body linearly from where it is to `body_target` (M, 3) over `duration` [s]
        while the cloth follows; returns the substep count used. `step(dt)` advances the cloth
        one substep (default `substep`; the differentiable simulation passes its own);
        deflated: `body_target` is already `deflate_contacts`'s (it depends on the body alone)."""
        from warp_kernels.collision import vertex_normals

        config = self.config
        if not deflated:
            body_target = self.deflate_contacts(body_target)
        wp.copy(self._body_a, self._body_b)
        wp.copy(self._normals_a, self._normals_b)
        self._body_b.assign(np.asarray(body_target, np.float32))
        vertex_normals(self.collider.faces, self._body_b, self._normals_b)
        if substeps is None:
            # the body near the garment at rest, and any collision vertex that comes within
            # `SUBSTEP_REACH` of the garment's bounding box now (a knee kicked up into the hem)
            start = self._body_a.numpy()
            x = self.x.numpy()
            lo, hi = x.min(0) - SUBSTEP_REACH, x.max(0) + SUBSTEP_REACH
            near = self.near_garment | (self._collidable & ((start >= lo) & (start <= hi)).all(1))
            moved = np.linalg.norm(body_target - start, axis=1)[near]
            largest = float(moved.max()) if moved.size else 0.0
            substeps = math.ceil(largest / config.max_body_step) if config.max_body_step > 0 else 1
            substeps = int(min(max(substeps, config.min_substeps), config.max_substeps))
        dt = duration / substeps
        for k in range(substeps):
            self.collider.set_points(self._body_a, self._body_b, (k + 1) / substeps, self._normals_a, self._normals_b)
            (step or self.substep)(dt)
        self.substeps_taken += substeps
        return substeps

    def substep(self, dt: float) -> None:
        from warp_kernels import cloth, collision

        config, data = self.config, self.data
        cloth.predict_positions(data, self.gravity, total_damping(config), dt, self.x_prev, self.x, self.v)
        data.distance_lambda.zero_()
        data.shear_lambda.zero_()
        for _ in range(config.iterations):
            cloth.solve_distance_constraints(data, dt, self.x)
            cloth.solve_shear_constraints(data, dt, self.x)
        self.limit_before_collision(self.x)
        self.query_faces(self.x)
        collision.collide_with_faces(self.collider, self._face, data.inv_mass, config.thickness, config.friction,
                                     self.x_prev, self.x, pinch_friction=config.pinch_friction, planes=self._planes,
                                     pinch_hold=config.pinch_hold)
        self.limit_after_collision(self.x)
        cloth.update_velocities(data, dt, config.max_speed, self.x_prev, self.x, self.v)

    # The strain limits of a substep are hard projections; `differentiable.py` passes its own
    # out-of-place `limit` (same arguments, returns the positions) to differentiate them.
    def _limit_in_place(self, x, max_stretch: float, sweeps: int, planes, max_compression: float, slack: float):
        from warp_kernels import cloth

        cloth.limit_strain(self.data, max_stretch, x, sweeps, planes, max_compression, slack)
        return x

    def limit_before_collision(self, x, limit: Callable | None = None):
        """Positions x (N,) vec3 after the strain limit (and self-collision when on); in place
        unless `limit` is given."""
        config, data = self.config, self.data
        limit = limit or self._limit_in_place
        if self.limit_strain and config.max_stretch > 0 and config.strain_limit_sweeps > 0:
            # before the collision (which stays last, so the cloth ends every substep outside the
            # body): cloth pinched between two overlapping body parts (armpit, wrist on the hip)
            # cannot accumulate stretch over the substeps there
            x = limit(x, config.max_stretch, config.strain_limit_sweeps, None, config.max_compression, 0.0)
        if self._grid is not None:
            radius = config.self_collision_radius
            self._grid.build(x, radius)
            from warp_kernels.self_collision import self_collide  # its own Warp module: compiled only when on

            self_collide(self._grid, self.rest, data.inv_mass, radius, x, self.x_tmp)
            wp.copy(x, self.x_tmp)
        return x

    def query_faces(self, x) -> None:
        """Each particle's closest trunk and limb faces, from a BVH query every
        `collision_query_interval` substeps (the closest faces move little in a few substeps)."""
        from warp_kernels import collision

        if self._query_age >= self.config.collision_query_interval:
            collision.closest_faces(self.collider, self.config.collision_query_distance, x, self._face)
            self._query_age = 0
        self._query_age += 1

    def limit_after_collision(self, x, limit: Callable | None = None):
        """Positions x after the contact-aware strain limit and the compression limit."""
        config = self.config
        limit = limit or self._limit_in_place
        if self.limit_strain and config.contact_max_stretch > 0 and config.contact_strain_sweeps > 0:
            # cloth held on two body parts that move apart (armpit as the arm swings out) is
            # stretched by the collision itself: limit it again, sliding along the body
            x = limit(x, config.contact_max_stretch, config.contact_strain_sweeps, self._planes, config.max_compression,
                      config.contact_slack)
        if self.limit_strain and config.max_compression > 0 and config.crush_limit_sweeps > 0:
            # an edge crushed across a crease (both ends pressed between arm and torso) cannot
            # lengthen along the body: the compression limit alone, no planes, no stretch limit
            x = limit(x, NO_STRETCH_LIMIT, config.crush_limit_sweeps, None, config.max_compression, 0.0)
        return x

    # --- measurements
    def signed_distance(self) -> np.ndarray:
        """(N,) signed distance [m] of every garment vertex to the collision body (negative inside;
        `MEASURE_DISTANCE` for vertices farther than that)."""
        from warp_kernels.collision import signed_distance

        return signed_distance(self.collider, self.x, MEASURE_DISTANCE, self._distance)

    def frame_metrics(self) -> dict[str, float]:
        from warp_kernels.cloth import edge_strain

        distance = self.signed_distance()
        strain = edge_strain(self.data, self.x)
        speed = np.linalg.norm(self.v.numpy(), axis=1)
        return {
            "penetration_share": float(np.mean(distance < -self.config.penetration_depth)),
            "penetration_max": float(max(0.0, -distance.min())) if distance.size else 0.0,
            "strain_mean": float(np.mean(np.abs(strain))) if strain.size else 0.0,
            "strain_max": float(np.max(np.abs(strain))) if strain.size else 0.0,
            "speed_max": float(speed.max()) if speed.size else 0.0,
        }

    def pinched_edges(self) -> np.ndarray:
        """(E,) bool: edges with a vertex near two body parts at once (its last BVH query found a
        trunk and a limb face within `collision_query_distance`), where cloth gets pinched."""
        face = self._face.numpy()
        near_both = (face[:, 0] >= 0) & (face[:, 1] >= 0)
        return near_both[self.edges].any(axis=1)

    def check(self, where: str, elapsed: float = 0.0) -> np.ndarray:
        """Positions (N, 3), or SimulationError when they are not finite or the cloth tore apart.

        The cloth tore apart when more than `BLOWUP_EDGE_SHARE` of the edges are stretched over
        `blowup_strain`, unless those edges are pinched between two body parts (`pinched_edges`),
        fewer than `PINCH_EDGE_SHARE` of all, none stretched over `blowup_pinch_strain`, and the
        pinch lasts (over consecutive checks `elapsed` [s] apart) at most `blowup_pinch_time`."""
        x = self.positions()
        if not np.all(np.isfinite(x)):
            bad = int(np.sum(~np.isfinite(x).all(1)))
            raise SimulationError(f"cloth simulation produced NaN/inf at {where} ({bad} vertices); "
                                  "try more substeps (simulate.min_substeps) or check the body motion")
        from warp_kernels.cloth import edge_strain

        # A blow-up stretches many edges; a few pinched between body parts (armpits) do not count.
        strain = np.abs(edge_strain(self.data, self.x)) if len(self.edges) else np.zeros(1)
        over = strain > self.config.blowup_strain
        torn = float(np.mean(over))
        pinch = self.pinched_edges() if len(self.edges) else np.zeros(1, bool)
        # edges away from a pinch torn, or so many edges torn that it is no local pinch
        loose = float(np.mean(over & ~pinch))
        widespread = torn > PINCH_EDGE_SHARE
        extreme = bool(np.any(pinch & (strain > self.config.blowup_pinch_strain)))
        self.pinch_torn_share = float(np.mean(over & pinch))
        if torn > BLOWUP_EDGE_SHARE and not (loose > BLOWUP_EDGE_SHARE or widespread or extreme):
            # a local pinch: tolerated while it recovers within simulate.blowup_pinch_time
            self.pinch_time += elapsed
            self.pinch_frames += 1
        else:
            self.pinch_time = 0.0
        lasting = self.pinch_time > self.config.blowup_pinch_time
        if loose > BLOWUP_EDGE_SHARE or widespread or extreme or lasting:
            why = ""
            if lasting:
                why = f" for {self.pinch_time:.2f} s (pinched between body parts; simulate.blowup_pinch_time)"
            elif extreme:
                why = f" (pinched edges beyond {self.config.blowup_pinch_strain * 100:.0f} %, simulate.blowup_pinch_strain)"
            raise SimulationError(
                f"cloth simulation blew up at {where}: {torn * 100:.1f} % of the edges are stretched over "
                f"{self.config.blowup_strain * 100:.0f} % (simulate.blowup_strain; max {strain.max() * 100:.0f} %){why}; "
                "the body probably moves too fast: raise simulate.max_substeps or check the body motion"
            )
        return x


def _check_fitted(sim: ClothSimulation, garment: Garment) -> float:
    """The share of a fitted user garment's vertices inside the body; InputError when the garment
    tore in fitting (too small) or stays inside the body."""
    from pipeline.core.errors import InputError

    config = sim.config
    share = float(np.mean(sim.signed_distance() < -config.penetration_depth))
    try:
        sim.check("the end of fitting")
    except SimulationError:
        raise InputError(
            f"garment {garment.source}: too small for the body (read in {garment.unit}): fitting it "
            f"stretches its edges over {config.blowup_strain * 100:.0f} %; --garment-units if the unit is wrong"
        ) from None
    if share > config.max_fit_penetration:
        raise InputError(
            f"garment {garment.source} (read in {garment.unit}): cannot be placed on the body: {share * 100:.1f} % of its vertices "
            f"stay inside the body after fitting (limit {config.max_fit_penetration * 100:.1f} %); "
            "is it a garment for the upper body, in a rest pose like the body's?"
        )
    return share


def _smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3 - 2 * s)


def _grown_body(skinner: BodySkinner, model: BodyModel, scale: float) -> np.ndarray:
    """Rest collision body shrunk towards its bones: each vertex moves to `scale` of its distance
    from the closest point on the bone (joint -> child joint) of its strongest joint."""
    joints = skinner.rest_joints
    children = model.children()
    main = skinner.joint_ids[:, 0]
    out = skinner.rest.copy()
    for j in range(len(joints)):
        mask = main == j
        if not mask.any():
            continue
        a = joints[j]
        b = joints[children[j][0]] if len(children[j]) == 1 else a
        ab = b - a
        denom = float(ab @ ab)
        p = skinner.rest[mask]
        t = np.clip(((p - a) @ ab) / denom, 0, 1) if denom > 1e-12 else np.zeros(len(p))
        bone = a + t[:, None] * ab
        out[mask] = bone + scale * (p - bone)
    return out


@dataclass(frozen=True, eq=False)
class Step:
    """One step of a simulation's timeline (`timeline`), applied by `ClothSimulation.apply`.

    kind: "body" teleports the body to `body` (M, 3) [m] at rest; "advance" moves it there over
    `duration` [s] (`substeps`: None = chosen from the body's speed); "rigid" moves the cloth by
    x -> R x + t (its velocities rotate with it); "fitted" ends a user garment's fitting (the cloth
    stops, gravity and the strain limits come back on); "record" does nothing (it marks frame 0,
    recorded after the pre-roll). gravity / limit_strain: the simulation's
    state during the step. check: where to check the cloth after the step ("" = no check);
    frame: the output frame recorded after the step (-1 = none)."""

    kind: str
    body: np.ndarray | None = None
    duration: float = 0.0
    substeps: int | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    gravity: bool = True
    limit_strain: bool = True
    check: str = ""
    frame: int = -1


def output_times(motion: DrivingMotion, config: SimulateConfig, duration: float | None = None) -> np.ndarray:
    """(K,) seconds of the output frames after the motion's first frame: k / output_fps, and the
    motion's last instant when the grid does not land on it."""
    total = motion.duration if duration is None else min(duration, motion.duration)
    grid_count = int(math.floor(total * config.output_fps + 1e-3)) + 1  # tolerate rates like 120.0005 Hz
    times = np.arange(grid_count) / config.output_fps
    if total - times[-1] > 1e-6:  # the motion ends between two grid samples: one more at its end
        times = np.append(times, total)
    return times


def timeline(garment: Garment, skinner: BodySkinner, body_model: BodyModel, motion: DrivingMotion,
             config: SimulateConfig, times: np.ndarray):
    """The steps of a simulation of `garment` (a generator of `Step`s): fitting (user garments),
    settling on the rest pose, the rigid move and the blend into the first frame, the hold, then
    one "advance" per output time in `times` (K,) [s] (frame 0 is recorded after the pre-roll)."""
    rest_body = skinner.rest
    frame_dt = 1.0 / config.output_fps
    if garment.needs_fitting and config.fit_time > 0:
        steps = max(4, int(round(config.fit_time * config.output_fps)))
        yield Step("body", body=_grown_body(skinner, body_model, 0.3), gravity=False, limit_strain=False)
        for k in range(steps):
            scale = 0.3 + 0.7 * _smoothstep((k + 1) / steps)
            yield Step("advance", body=_grown_body(skinner, body_model, scale), duration=config.fit_time / steps,
                       substeps=config.min_substeps, gravity=False, limit_strain=False)
        yield Step("fitted", check="the end of fitting")
    else:
        yield Step("body", body=rest_body)
    for k in range(max(0, int(round(config.settle_time / frame_dt)))):
        yield Step("advance", body=rest_body, duration=frame_dt)
    # move rigidly to the first frame's root, then blend the joints in
    rot0, trans0 = motion.sample(0.0)
    identity = np.zeros_like(rot0)
    identity[:, 3] = 1.0
    start_root = rot0.copy()
    start_root[1:] = identity[1:]
    R, t = skinner.root_transform(start_root, trans0)
    yield Step("rigid", R=R, t=t, check="the end of settling")
    yield Step("body", body=skinner.pose(start_root, trans0))
    blend_frames = max(0, int(round(config.blend_time / frame_dt)))
    for k in range(blend_frames):
        rotations = unitquat_nlerp(start_root, rot0, _smoothstep((k + 1) / blend_frames))
        yield Step("advance", body=skinner.pose(rotations, trans0), duration=frame_dt)
    # then hold the first frame: cloth the blend left pinched (arms down on the torso) slides free
    # before anything is recorded
    first = skinner.pose(rot0, trans0)
    hold = max(0, int(round(config.hold_time / frame_dt)))
    for k in range(hold):
        yield Step("advance", body=first, duration=frame_dt)
    yield Step("record", check="the end of the pre-roll", frame=0)
    for k in range(1, len(times)):
        rotations, trans = motion.sample(float(times[k]))
        yield Step("advance", body=skinner.pose(rotations, trans), duration=float(times[k] - times[k - 1]), frame=k)


def simulate_garment(
    garment: Garment,
    body_model: BodyModel,
    motion: DrivingMotion,
    config: SimulateConfig,
    *,
    duration: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulatedGarment:
    """Simulate `garment` on `body_model` driven by `motion`.

    Args:
        garment: rest garment on the rest body (mean shape or the motion's betas).
        duration: seconds of the motion to record (None = all of it).
        progress: called with (frames done, frame count) after every output frame.
    Returns:
        The animation with `metrics`: per-frame lists `penetration_share` (share of vertices deeper
        than `config.penetration_depth` inside the collision body), `penetration_max` [m],
        `strain_mean`, `strain_max` (relative edge length change), `speed_max` [m/s],
        `pinch_torn_share` (share of edges over `blowup_strain` at a tolerated pinch), `substeps`,
        `step_ms` (wall time of the frame's cloth step, 0 for frame 0); and summary values
        (`strain_mean_overall` (the mean of `strain_mean`), `*_peak`, `after_preroll_penetration_share`,
        `ms_per_frame` (cloth steps alone), `ms_per_frame_total` (with posing the body and the
        metrics), ...).
    Raises:
        SimulationError on NaN or blow-up; InputError when a user garment cannot be fitted.
    """
    started = time.perf_counter()
    skinner = BodySkinner(body_model, motion.betas, config.body_inflation, exclude_hands=config.collision_exclude_hands)
    sim = ClothSimulation(garment, skinner, config)
    times = output_times(motion, config, duration)
    steps = timeline(garment, skinner, body_model, motion, config, times)
    preroll: dict[str, float] = {}
    for step in steps:
        sim.apply(step)
        if step.kind == "fitted":
            preroll["fit_penetration_share"] = _check_fitted(sim, garment)
        elif step.check:
            sim.check(step.check)
        if step.frame == 0:
            break

    frame_count = len(times)
    points = np.empty((frame_count, garment.vertex_count, 3), np.float32)
    keys = ("penetration_share", "penetration_max", "strain_mean", "strain_max", "speed_max", "pinch_torn_share",
            "substeps", "step_ms")
    per_frame: dict[str, list[float]] = {k: [] for k in keys}

    def record(k: int, substeps: int, step_ms: float) -> None:
        where = f"output frame {k} (t = {times[k]:.3f} s)"
        points[k] = sim.check(where, float(times[k] - times[k - 1]) if k else 0.0)
        for key, value in sim.frame_metrics().items():
            per_frame[key].append(value)
        per_frame["pinch_torn_share"].append(sim.pinch_torn_share)
        per_frame["substeps"].append(substeps)
        per_frame["step_ms"].append(step_ms)
        if progress is not None:
            progress(k + 1, frame_count)

    preroll_seconds = time.perf_counter() - started
    record_started = time.perf_counter()
    record(0, 0, 0.0)
    step_seconds = 0.0
    for step in steps:
        step_started = time.perf_counter()
        substeps = sim.apply(step)
        seconds = time.perf_counter() - step_started
        step_seconds += seconds
        record(step.frame, substeps, 1000.0 * seconds)
    record_seconds = time.perf_counter() - record_started
    body_frame_share = _body_frame_penetration(sim, skinner, motion, times, points, config.penetration_depth)

    metrics: dict = dict(per_frame)
    metrics.update(preroll)
    metrics.update(
        {
            "frame_count": frame_count,
            "vertex_count": garment.vertex_count,
            "after_preroll_penetration_share": per_frame["penetration_share"][0],
            # inside the skin at every frame of the body, not only at the garment's samples (the body
            # moves between them); the peak is the larger of that and the samples' own figure
            "penetration_share_body_frames": body_frame_share.tolist(),
            "penetration_share_peak": float(max(max(per_frame["penetration_share"]), body_frame_share.max(initial=0.0))),
            "penetration_share_peak_samples": float(max(per_frame["penetration_share"])),
            "penetration_share_mean": float(np.mean(per_frame["penetration_share"])),
            "strain_mean_overall": float(np.mean(per_frame["strain_mean"])),
            "strain_max_peak": float(max(per_frame["strain_max"])),
            "speed_max_peak": float(max(per_frame["speed_max"])),
            "pinch_torn_share_peak": float(max(per_frame["pinch_torn_share"])),
            "pinch_frames": sim.pinch_frames,
            "substeps_mean": float(np.mean(per_frame["substeps"][1:])) if frame_count > 1 else 0.0,
            "preroll_seconds": preroll_seconds,
            "record_seconds": record_seconds,
            "ms_per_frame": 1000.0 * step_seconds / max(frame_count - 1, 1),
            "ms_per_frame_total": 1000.0 * record_seconds / max(frame_count - 1, 1),
        }
    )
    return SimulatedGarment(garment=garment, points=points, fps=config.output_fps, start_time=motion.start_time,
                            metrics=metrics, times=times)
