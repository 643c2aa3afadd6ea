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


STENCIL = np.array([-4.0, -3.0, -2.0, -1.0, 1.0, 2.0, 3.0, 4.0]) / 4.0
"""Offsets (in units of a parameter's step) of the finite-difference points: the slope is the
least-squares line through them. A single central difference is noisy where contacts switch on
and off or the effect is near float32 resolution (one step size gives 0.096, the next 0.121 for a
gradient of 0.115); the line averages over the switches."""


def _check(sim, loss, names, steps, bounds, velocity=None, frame=1):
    """{name: (autodiff, finite difference)} of d loss / d coordinate (log10 for positive
    parameters, metres for the ease), asserting |ad - fd| <= bound * |fd| per name."""
    from stages.simulate.differentiable import LOG_PARAMETERS

    base = sim.values()
    grad = sim.evaluate({}, loss, [frame], velocity=velocity).gradient
    table = {}
    for name in names:
        offsets = steps[name] * STENCIL
        if name in LOG_PARAMETERS:
            values, slope = base[name] * 10.0**offsets, base[name] * np.log(10.0)
        else:
            values, slope = base[name] + offsets, 1.0
        losses = [sim.evaluate({name: float(value)}, loss, [frame], gradient=False, velocity=velocity).loss
                  for value in values]
        table[name] = (grad[name] * slope, float(np.polyfit(offsets, losses, 1)[0]))
    for name, (ad, fd) in table.items():
        assert abs(ad - fd) <= bounds[name] * abs(fd), (name, ad, fd, table)
    return table, grad


def test_gradients_match_finite_differences_without_contact(tiny_tshirt, body_model):
    """A garment thrown in the air, far from the body (no contact, no strain limits): bend,
    density and ease to 5 %; stretch, shear, air drag and damping to 30 %: their effect over one
    frame is near float32 resolution (measured 6 / 14 / 0.5 / 19 %; single central differences
    of the damping spread from -1.14e-3 to -1.65e-3 over steps 0.05-0.8, the gradient is
    -1.37e-3); no friction gradient."""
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
    bounds = {"stretch_compliance": 0.3, "shear_compliance": 0.3, "air_drag": 0.3, "damping": 0.3,
              "bend_compliance": 0.05, "areal_density": 0.05, "garment_ease": 0.05}
    table, grad = _check(sim, _linear_loss(far.vertex_count), names, steps, bounds, velocity)
    assert grad["friction"] == 0.0


def test_gradients_match_finite_differences_with_body_contact(tiny_tshirt, body_model):
    """On the moving body with the default strain limits (collision, friction and the hard
    projections, which switch on and off): the gradient is the derivative of the piece the
    simulation is on, finite differences average over the switches; bending and density, which
    shape the whole frame, to 10 % (measured 3 % and 3 %)."""
    from stages.simulate import procedural_motion
    from stages.simulate.differentiable import DifferentiableSimulation

    sim = DifferentiableSimulation(tiny_tshirt, body_model, procedural_motion("arms", duration=0.2, fps=30.0),
                                   _one_frame_config(), 1)
    names = ("bend_compliance", "areal_density")
    _check(sim, _linear_loss(tiny_tshirt.vertex_count), names, {n: 0.02 for n in names}, {n: 0.1 for n in names})


def test_contact_dominated_gradients_have_the_finite_differences_sign_on_most_garments(body_model):
    """Ease, friction and air drag with body contact: the projections that switch on and off
    take most of their effect over one frame (friction decides which particles stick; air drag's
    effect is ~1 % of the bending's), so the gradient of the piece the simulation is on has the
    finite differences' sign on most garments, not their size. Over the tshirt at 250-345
    vertices, slope ratios gradient / finite differences measured: ease 0.31-1.02 with one
    garment in five of the opposite sign (on this body and on the previous build's, where the
    300-vertex one happened to agree to 12 %), friction -0.47-6.3 (median 1.5), air drag
    0.06-1.7 (median 0.2). Per parameter: four of five in sign; the median ratio of the ease
    within 0.25-4, of friction 0.2-5."""
    from stages.simulate import build_builtin_garment, procedural_motion
    from stages.simulate.differentiable import DifferentiableSimulation

    names = ("garment_ease", "friction", "air_drag")
    steps = {"garment_ease": 2e-4, "friction": 0.02, "air_drag": 0.1}
    ratios = {n: [] for n in names}
    for count in (260, 280, 300, 320, 340):
        garment = build_builtin_garment("tshirt", body_model, vertex_count=count)
        sim = DifferentiableSimulation(garment, body_model, procedural_motion("arms", duration=0.2, fps=30.0),
                                       _one_frame_config(), 1)
        table, _ = _check(sim, _linear_loss(garment.vertex_count), names, steps, {n: np.inf for n in names})
        for n in names:
            ratios[n].append(table[n][0] / table[n][1])
    for n in names:
        assert sum(r > 0 for r in ratios[n]) >= 4, (n, ratios)
    for n, (low, high) in {"garment_ease": (0.25, 4.0), "friction": (0.2, 5.0)}.items():
        assert low <= float(np.median(ratios[n])) <= high, (n, ratios)


def test_the_forward_pass_is_the_forward_solver(tiny_tshirt, body_model):
    """What the fit evaluates is what `pipeline run` simulates with the same values: the same
    algorithm in the same order, in fewer launches (fused sweeps, probed limits), so equal up to
    float32 rounding, which contacts then amplify as they do in the forward solver itself. The
    bound is the forward solver's own spread: the same run with the bending compliance changed by
    a millionth (measured: the two paths differ by 8e-6 m at the first frame, then 0.6-1.6x that
    spread, up to 3 mm by frame 6)."""
    from pipeline.core.config import SimulateConfig
    from stages.simulate import procedural_motion, simulate_garment
    from stages.simulate.differentiable import DifferentiableSimulation

    motion = procedural_motion("arms", duration=0.2, fps=30.0)
    common = dict(settle_time=0.1, blend_time=0.1, hold_time=0.0, areal_density=0.25)
    animation = simulate_garment(tiny_tshirt, body_model, motion, SimulateConfig(bend_compliance=0.03, **common))
    nudged = simulate_garment(tiny_tshirt, body_model, motion, SimulateConfig(bend_compliance=0.03 * (1 + 1e-6), **common))
    base = SimulateConfig(settle_time=0.1, blend_time=0.1, hold_time=0.0)
    sim = DifferentiableSimulation(tiny_tshirt, body_model, motion, base, animation.frame_count - 1)
    frames = list(range(animation.frame_count))
    result = sim.evaluate({"bend_compliance": 0.03, "areal_density": 0.25}, lambda p: (0.0, {}), frames, gradient=False)
    apart = [float(np.abs(result.points[k] - animation.points[k]).max()) for k in frames]
    spread = [float(np.abs(nudged.points[k] - animation.points[k]).max()) for k in frames]
    assert apart[0] <= 2e-5, apart
    for k in frames:  # up to each frame: the largest difference so far against the solver's own
        assert max(apart[: k + 1]) <= 3.0 * max(spread[: k + 1]) + 2e-5, (k, apart, spread)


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
    the gradient of the per-colour kernels that Warp's tape differentiates, to 2e-4 relative
    (float32 sums in another order; measured up to 1.1e-4, the areal density's)."""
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
        assert grads[0][name] == pytest.approx(grads[1][name], rel=2e-4, abs=1e-9), name


def test_kept_tapes_checkpoints_and_a_deferred_backward_give_one_gradient(tiny_tshirt, body_model):
    """The tapes kept from the forward pass (inside `tape_memory_mb`), the checkpointed
    re-simulation (no budget) and a mixture (a budget for some steps) back-propagate the same
    trajectory: the same gradient to the bit; so does a backward pass deferred after the forward
    one, which another evaluation in between makes invalid."""
    from pipeline.core.config import SimulateConfig
    from stages.simulate import procedural_motion
    from stages.simulate.differentiable import DifferentiableSimulation

    config = SimulateConfig(settle_time=0.1, blend_time=0.1, hold_time=0.0)
    sim = DifferentiableSimulation(tiny_tshirt, body_model, procedural_motion("arms", duration=0.2, fps=30.0), config, 3)
    loss = _linear_loss(tiny_tshirt.vertex_count, frame=3)
    kept = sim.evaluate({}, loss, [1, 3]).gradient
    all_kept = sim.tapes_kept
    advances = sum(1 for step in sim.steps if step.kind == "advance")
    assert all_kept == advances
    per_step = sim.substep_tape_bytes() * max(config.max_substeps, config.min_substeps) / 2**20
    sim.tape_memory_mb = 2.5 * per_step  # the first steps' tapes kept, the rest re-simulated
    mixed = sim.evaluate({}, loss, [1, 3]).gradient
    assert 2 <= sim.tapes_kept < advances
    sim.tape_memory_mb = 0.0
    checkpointed = sim.evaluate({}, loss, [1, 3]).gradient
    assert sim.tapes_kept == 0
    assert kept == mixed == checkpointed
    assert any(value != 0.0 for value in kept.values())

    sim.tape_memory_mb = 1024.0
    deferred = sim.evaluate({}, loss, [1, 3], defer=True)
    assert deferred.gradient is None
    assert deferred.backward() == kept
    stale = sim.evaluate({}, loss, [1, 3], defer=True)
    sim.evaluate({"bend_compliance": 0.05}, loss, [1, 3], gradient=False)
    with pytest.raises(RuntimeError, match="deferred"):
        stale.backward()
