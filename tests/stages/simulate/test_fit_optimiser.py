"""The garment fit's optimiser parts: the residuals behind its losses, the trust-region step and
the Jacobian estimate of its Gauss-Newton model (no simulation: these are exact algebra)."""

import numpy as np
import pytest

from stages.simulate import fit


def _frames(rng, count=3, n=40):
    return {f: rng.normal(size=(n, 3)) * 0.1 for f in range(count)}


def test_vertex_and_chamfer_residuals_square_to_the_loss_and_its_gradient():
    rng = np.random.default_rng(1)
    target = _frames(rng)
    points = {f: x + rng.normal(size=x.shape) * 0.003 for f, x in target.items()}
    for loss, frames in ((fit.vertex_loss(target), list(target)), (fit.chamfer_loss(1, rng.normal(size=(55, 3)) * 0.1), [1])):
        value, grads = loss(points)
        r = loss.residuals(points)
        assert float(r @ r) == pytest.approx(value, rel=1e-9)
        # d |r|^2 / d x by central differences on one coordinate of one vertex
        frame, h = frames[0], 1e-7
        bumped = {f: x.copy() for f, x in points.items()}
        bumped[frame][5, 1] += h
        up = loss.residuals(bumped)
        bumped[frame][5, 1] -= 2 * h
        down = loss.residuals(bumped)
        assert (float(up @ up) - float(down @ down)) / (2 * h) == pytest.approx(grads[frame][5, 1], rel=1e-4)


def test_trust_region_step_is_newtons_inside_and_on_the_radius_outside():
    H = np.array([[4.0, 1.0], [1.0, 3.0]])
    g = np.array([0.5, -0.2])
    newton = -np.linalg.solve(H, g)
    assert np.allclose(fit._trust_region_step(H, g, 10.0), newton)
    short = fit._trust_region_step(H, g, 0.5 * np.linalg.norm(newton))
    assert np.linalg.norm(short) == pytest.approx(0.5 * np.linalg.norm(newton), rel=1e-6)
    assert float(g @ short) < 0.0  # downhill
    # singular and indefinite curvature: a step of the full radius, downhill
    for bad in (np.diag([1.0, 0.0]), np.diag([1.0, -2.0])):
        d = fit._trust_region_step(bad, g, 0.3)
        assert np.linalg.norm(d) == pytest.approx(0.3, rel=1e-6)
        assert float(g @ d + 0.5 * d @ bad @ d) < 0.0


def test_jacobian_estimate_matches_secants_and_the_gradient_and_recovers_a_linear_map():
    rng = np.random.default_rng(2)
    true = rng.normal(size=(30, 3))
    J = np.zeros_like(true)
    for s in rng.normal(size=(4, 3)):
        before = J.copy()
        J = fit._broyden(J, s, true @ s)
        assert np.allclose(J @ s, true @ s)  # the secant holds
        across = np.linalg.svd(s[None])[2][1:].T
        assert np.allclose(J @ across, before @ across)  # nothing changes across the step
    J = np.zeros_like(true)
    for s in np.linalg.qr(rng.normal(size=(3, 3)))[0].T * 0.2:
        J = fit._broyden(J, s, true @ s)
    assert np.allclose(J, true)  # three orthogonal secants of a linear map give it exactly
    r = rng.normal(size=30)
    g = 2.0 * true.T @ r + rng.normal(size=3)
    consistent = fit._gradient_consistent(J, r, g)
    assert np.allclose(2.0 * consistent.T @ r, g)
    assert np.allclose(consistent - J, np.outer(r, (consistent - J).T @ r) / (r @ r))  # a change along r only


def test_unexplored_directions_are_those_no_step_went_along():
    assert np.allclose(fit._unexplored([], 3), np.eye(3))
    rest = fit._unexplored([np.array([1.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.0])], 3)
    assert np.allclose(rest, np.diag([0.0, 0.0, 1.0]))
    assert np.allclose(fit._unexplored([np.eye(3)[k] for k in range(3)], 3), 0.0)
