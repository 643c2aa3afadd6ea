"""Gradients of the garment simulation (`stages.simulate.differentiable`) against central finite
differences, with and without body contact, and the forward pass against the forward solver."""

from __future__ import annotations

import numpy as np
import pytest

GRADIENT_VERTICES = 300


@pytest.fixture(scope="module")
def tiny_tshirt(body_model):
    from stages.simulate import build_builtin_garment

    return build_builtin_garment("tshirt", body_model, vertex_count=GRADIENT_VERTICES)


def _one_frame_config(**changes):
    """One output frame of 12 substeps straight from the rest garment (no pre-roll)."""
    from pipeline.core.config import SimulateConfig

    return SimulateConfig(settle_time=0.0, blend_time=0.0, hold_time=0.0, min_substeps=12, max_substeps=12, **changes)


def _linear_loss(count: int, frame: int = 1):
    """loss = sum(W * x) at one frame, W fixed random (N, 3): every vertex and direction counts."""
    weights = np.random.default_rng(7).normal(size=(count, 3))

    def loss(points):
        return float((weights * points[frame]).sum()), {frame: weights}

    return loss


def _check(sim, loss, names, steps, bounds, velocity=None, frame=1):
    """{name: (autodiff, finite difference)} of d loss / d coordinate (log10 for positive
    parameters, metres for the ease), asserting |ad - fd| <= bound * |fd| per name."""
    from stages.simulate.differentiable import LOG_PARAMETERS

    base = sim.values()
    grad = sim.evaluate({}, loss, [frame], velocity=velocity).gradient
    table = {}
    for name in names:
        h = steps[name]
        if name in LOG_PARAMETERS:
            up, down, slope = base[name] * 10**h, base[name] * 10**-h, base[name] * np.log(10.0)
        else:
            up, down, slope = base[name] + h, base[name] - h, 1.0
        plus = sim.evaluate({name: up}, loss, [frame], gradient=False, velocity=velocity).loss
        minus = sim.evaluate({name: down}, loss, [frame], gradient=False, velocity=velocity).loss
        table[name] = (grad[name] * slope, (plus - minus) / (2 * h))
    for name, (ad, fd) in table.items():
        assert abs(ad - fd) <= bounds[name] * abs(fd), (name, ad, fd, table)
    return table, grad


def test_gradients_match_finite_differences_without_contact(tiny_tshirt, body_model):
    """A garment thrown in the air, far from the body (no contact, no strain limits): bend,
    density and ease to 5 %, damping to 10 %, stretch, shear and air drag (whose effect over one
    frame is near float32 resolution: measured 22 / 11 / 12 %) to 30 %; no friction gradient."""
    from stages.simulate import procedural_motion
    from stages.simulate.differentiable import DifferentiableSimulation
    from stages.simulate.garments import Garment

    far = Garment(name="far", vertices=tiny_tshirt.vertices + [2.0, 0.0, 0.0], faces=tiny_tshirt.faces, source="test")
    # soft and damped enough that every term shapes the motion within one frame
    config = _one_frame_config(stretch_compliance=1e-3, shear_compliance=1.0, bend_compliance=1e-2, damping=2.0,
                               air_drag=0.5, max_stretch=0.0, contact_strain_sweeps=0, crush_limit_sweeps=0,
                               max_compression=0.0)
    sim = DifferentiableSimulation(far, body_model, procedural_motion("still", duration=0.2, fps=30.0), config, 1)
    velocity = np.random.default_rng(3).normal(scale=1.0, size=(far.vertex_count, 3))
    names = ("stretch_compliance", "shear_compliance", "bend_compliance", "areal_density", "damping", "air_drag",
             "garment_ease")
    steps = {n: 0.05 for n in names} | {"garment_ease": 5e-4, "damping": 0.1}
    bounds = {"stretch_compliance": 0.3, "shear_compliance": 0.3, "air_drag": 0.3, "damping": 0.1,
              "bend_compliance": 0.05, "areal_density": 0.05, "garment_ease": 0.05}
    table, grad = _check(sim, _linear_loss(far.vertex_count), names, steps, bounds, velocity)
    assert grad["friction"] == 0.0


def test_gradients_match_finite_differences_with_body_contact(tiny_tshirt, body_model):
    """On the moving body with the default strain limits (collision, friction and the hard
    projections, which switch on and off): the gradient is the derivative of the piece the
    simulation is on, finite differences average over the switches; measured: bend 0.6 %,
    density 3 %, ease 11 %, air drag 7 %, friction 37 % (it decides which particles stick)."""
    from stages.simulate import procedural_motion
    from stages.simulate.differentiable import DifferentiableSimulation

    sim = DifferentiableSimulation(tiny_tshirt, body_model, procedural_motion("arms", duration=0.2, fps=30.0),
                                   _one_frame_config(), 1)
    names = ("bend_compliance", "areal_density", "friction", "garment_ease", "air_drag")
    steps = {"bend_compliance": 0.02, "areal_density": 0.02, "friction": 0.02, "garment_ease": 2e-4, "air_drag": 0.1}
    bounds = {"bend_compliance": 0.1, "areal_density": 0.1, "friction": 0.6, "garment_ease": 0.25, "air_drag": 0.2}
    _check(sim, _linear_loss(tiny_tshirt.vertex_count), names, steps, bounds)


def test_the_forward_pass_is_the_forward_solver(tiny_tshirt, body_model):
    """What the fit evaluates is what `pipeline run` simulates with the same values."""
    from pipeline.core.config import SimulateConfig
    from stages.simulate import procedural_motion, simulate_garment
    from stages.simulate.differentiable import DifferentiableSimulation

    config = SimulateConfig(settle_time=0.1, blend_time=0.1, hold_time=0.0, bend_compliance=0.03, areal_density=0.25)
    motion = procedural_motion("arms", duration=0.2, fps=30.0)
    animation = simulate_garment(tiny_tshirt, body_model, motion, config)
    base = SimulateConfig(settle_time=0.1, blend_time=0.1, hold_time=0.0)
    sim = DifferentiableSimulation(tiny_tshirt, body_model, motion, base, animation.frame_count - 1)
    frames = list(range(animation.frame_count))
    result = sim.evaluate({"bend_compliance": 0.03, "areal_density": 0.25}, lambda p: (0.0, {}), frames, gradient=False)
    for k in frames:
        np.testing.assert_allclose(result.points[k], animation.points[k], atol=1e-6)


def test_self_collision_is_refused(tiny_tshirt, body_model):
    from pipeline.core.config import SimulateConfig
    from pipeline.core.errors import InputError
    from stages.simulate import procedural_motion
    from stages.simulate.differentiable import DifferentiableSimulation

    with pytest.raises(InputError, match="self_collision"):
        DifferentiableSimulation(tiny_tshirt, body_model, procedural_motion("still", duration=0.1),
                                 SimulateConfig(self_collision=True), 0)


def test_fused_sweeps_adjoint_matches_the_taped_colours(tiny_tshirt, body_model):
    """The hand-written adjoint of the fused constraint sweeps (`warp_kernels.cloth_adjoint`) gives
    the gradient of the per-colour kernels that Warp's tape differentiates, to 1e-4 relative."""
    from pipeline.core.config import SimulateConfig
    from stages.simulate import procedural_motion
    from stages.simulate.differentiable import PARAMETERS, DifferentiableSimulation

    config = SimulateConfig(settle_time=0.1, blend_time=0.0, hold_time=0.0, stretch_compliance=1e-4,
                            shear_compliance=1e-2)
    motion = procedural_motion("arms", duration=0.2, fps=30.0)
    loss = _linear_loss(tiny_tshirt.vertex_count, frame=2)
    grads = [DifferentiableSimulation(tiny_tshirt, body_model, motion, config, 2, fused_sweeps=fused)
             .evaluate({}, loss, [2]).gradient for fused in (True, False)]
    for name in PARAMETERS:
        assert grads[0][name] == pytest.approx(grads[1][name], rel=1e-4, abs=1e-9), name
