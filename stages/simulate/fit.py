"""Fit a garment's material and size to a target drape, with gradients through the simulation.

`fit_parameters` minimises a loss of the simulated garment against a target (`vertex_loss`:
the mean squared vertex distance over the target's frames, or `chamfer_loss` at one frame for a
scan or point cloud) over chosen `[simulate]` parameters with a trust-region quasi-Newton
method, every step one forward simulation and one backward pass of `DifferentiableSimulation`. The optimiser works in
well-scaled coordinates: log10 of the compliances, the areal density and the air drag; the
ease in centimetres; the damping [1/s] and the friction coefficient as they are. Losses are in mm^2.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pipeline.core.errors import InputError

from .differentiable import LOG_PARAMETERS, PARAMETERS, DifferentiableSimulation, LossFunction

__all__ = ["FitResult", "BOUNDS", "vertex_loss", "chamfer_loss", "rms_mm", "fit_parameters", "parse_params",
           "to_coordinate", "from_coordinate"]

MM2 = 1.0e6
"""m^2 -> mm^2."""

BOUNDS: dict[str, tuple[float, float]] = {
    "stretch_compliance": (1e-9, 1e-3),
    "shear_compliance": (1e-8, 1e-2),
    "bend_compliance": (1e-5, 1.0),
    "areal_density": (0.03, 1.0),
    "damping": (0.0, 5.0),
    "friction": (0.0, 1.5),
    "air_drag": (1e-4, 1.0),
    "garment_ease": (-0.01, 0.06),
}
"""The range each fitted parameter is kept in (units of `[simulate]`): a garment fit searches
fabrics from chiffon to denim, sizes from tight to loose."""


def parse_params(text: str) -> list[str]:
    """Names of `--params a,b,...`; InputError for an unknown one."""
    names = [p.strip() for p in str(text).split(",") if p.strip()]
    unknown = [n for n in names if n not in PARAMETERS]
    if not names or unknown:
        raise InputError(f"--params {text!r}: choose from {', '.join(PARAMETERS)}"
                         + (f" (unknown: {', '.join(unknown)})" if unknown else ""))
    return list(dict.fromkeys(names))


def to_coordinate(name: str, value: float) -> float:
    """The optimiser's coordinate of a parameter value."""
    if name in LOG_PARAMETERS:
        return float(np.log10(value))
    return float(value * 100.0) if name == "garment_ease" else float(value)


def from_coordinate(name: str, z: float) -> float:
    if name in LOG_PARAMETERS:
        return float(10.0 ** z)
    return float(z / 100.0) if name == "garment_ease" else float(z)


def _coordinate_slope(name: str, value: float) -> float:
    """d value / d coordinate."""
    if name in LOG_PARAMETERS:
        return float(value * np.log(10.0))
    return 0.01 if name == "garment_ease" else 1.0


def vertex_loss(target: dict[int, np.ndarray]) -> LossFunction:
    """Mean over the target's frames and vertices of |x - target|^2 [mm^2]."""
    count = len(target)

    def loss(points: dict[int, np.ndarray]):
        value, grads = 0.0, {}
        for frame, goal in target.items():
            d = points[frame] - goal
            value += MM2 * float((d * d).sum()) / (len(d) * count)
            grads[frame] = (2.0 * MM2 / (len(d) * count)) * d
        return value, grads

    return loss


def chamfer_loss(frame: int, cloud: np.ndarray) -> LossFunction:
    """Symmetric chamfer distance at one frame between the garment's vertices and a point cloud
    (P, 3) [m]: the mean squared distance from each point to its nearest vertex plus that from
    each vertex to its nearest point [mm^2]."""
    from scipy.spatial import cKDTree

    cloud = np.asarray(cloud, np.float64)
    cloud_tree = cKDTree(cloud)

    def loss(points: dict[int, np.ndarray]):
        x = points[frame]
        to_cloud, nearest_point = cloud_tree.query(x)
        to_garment, nearest_vertex = cKDTree(x).query(cloud)
        value = MM2 * (float(np.mean(to_cloud**2)) + float(np.mean(to_garment**2)))
        grad = (2.0 * MM2 / len(x)) * (x - cloud[nearest_point])
        np.add.at(grad, nearest_vertex, (2.0 * MM2 / len(cloud)) * (x[nearest_vertex] - cloud))
        return value, {frame: grad}

    return loss


def rms_mm(loss_value: float, chamfer: bool) -> float:
    """The RMS distance [mm] a loss value [mm^2] stands for (the chamfer loss sums two means)."""
    return float(np.sqrt(max(loss_value, 0.0) / (2.0 if chamfer else 1.0)))


@dataclass
class FitResult:
    """A fit: the fitted values of the parameters and where it started, the loss [mm^2] after each
    iteration (the first: the start), every evaluation's loss and values, and the wall time."""

    params: dict[str, float]
    initial: dict[str, float]
    loss: list[float]
    evaluations: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    seconds_per_evaluation: float = 0.0

    @property
    def best_loss(self) -> float:
        return float(min(e["loss"] for e in self.evaluations)) if self.evaluations else float("nan")


def fit_parameters(sim: DifferentiableSimulation, loss: LossFunction, frames, params: list[str], *,
                   iterations: int = 30, start: dict[str, float] | None = None, step: float = 0.3,
                   progress: Callable[[int, int, float], None] | None = None) -> FitResult:
    """Fit `params` (names in `PARAMETERS`) to `loss` of the garment at `frames`, from `start`
    (default: the config's values), in `iterations` evaluations of the loss and its gradient;
    the result is the best evaluation. progress(iteration, iterations, loss) after each.

    The optimiser is a trust-region quasi-Newton method on the coordinates (`to_coordinate`):
    a BFGS model of the curvature from the gradients, a step to the model's minimum no longer
    than the trust radius (`step` at first: decades of a compliance, centimetres of ease),
    accepted when the loss falls (the radius grows) and refused otherwise (it halves). Contacts
    switching on and off make the loss rough at small scales, where a line search (L-BFGS-B)
    stalls; the coupled directions (bending against density) need the curvature, which a
    first-order method (Adam) lacks."""
    started = time.perf_counter()
    initial = sim.values(start)
    lower = np.array([to_coordinate(n, BOUNDS[n][0]) for n in params])
    upper = np.array([to_coordinate(n, BOUNDS[n][1]) for n in params])
    evaluations: list[dict] = []

    def evaluate(z: np.ndarray, with_gradient: bool = True):
        values = {n: from_coordinate(n, float(v)) for n, v in zip(params, z)}
        result = sim.evaluate({**initial, **values}, loss, frames, gradient=with_gradient)
        evaluations.append({"loss": result.loss, "params": values, "seconds": time.perf_counter() - started})
        if not with_gradient:
            return result.loss, None
        return result.loss, np.array([result.gradient[n] * _coordinate_slope(n, values[n]) for n in params])

    z = np.array([to_coordinate(n, initial[n]) for n in params])
    f, g = evaluate(z)
    curve = [f]
    radius = float(step)
    # the first step moves every coordinate alike (each gradient entry scaled to the radius): the
    # parameters' gradients differ by orders of magnitude, and the largest would take it alone
    hessian = np.diag(np.maximum(np.abs(g), 1e-12 * max(float(np.abs(g).max()), 1e-30)) * np.sqrt(len(params)) / radius)
    for iteration in range(1, int(iterations) + 1):
        try:
            move = -np.linalg.solve(hessian, g)
        except np.linalg.LinAlgError:
            move = -g / max(float(np.linalg.norm(g)), 1e-12) * radius
        length = float(np.linalg.norm(move))
        if length > radius:
            move *= radius / length
        trial = np.clip(z + move, lower, upper)
        f_new, g_new = evaluate(trial, with_gradient=iteration < iterations)
        if g_new is not None:
            s_vec, y_vec = trial - z, g_new - g
            sy = float(s_vec @ y_vec)
            if sy > 1e-12 * float(np.linalg.norm(s_vec) * np.linalg.norm(y_vec)):
                hs = hessian @ s_vec
                hessian = hessian + np.outer(y_vec, y_vec) / sy - np.outer(hs, hs) / float(s_vec @ hs)
        if f_new < f:
            if float(np.linalg.norm(trial - z)) >= 0.9 * radius:
                radius = min(2.0 * radius, 4.0 * step)
            z, f = trial, f_new
            if g_new is not None:
                g = g_new
        else:
            radius *= 0.5
        curve.append(f)
        if progress is not None:
            progress(iteration, iterations, f)
    best = min(evaluations, key=lambda e: e["loss"])
    seconds = time.perf_counter() - started
    return FitResult(params=dict(best["params"]), initial={n: initial[n] for n in params}, loss=curve,
                     evaluations=evaluations, seconds=seconds, seconds_per_evaluation=seconds / max(len(evaluations), 1))
