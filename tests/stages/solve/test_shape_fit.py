"""The feed-forward shape fit: the take's betas move towards the subject's, the markers fit better."""

from __future__ import annotations

import numpy as np

from pipeline.core.config import load_config
from stages.solve.inference import solve_markers


def test_shape_fit_finds_the_subjects_shape(demo_walk, demo_take):
    """Bring the solved body's rest surface closer to the demo subject's than the network's
    shape, and the residual down (measured: 8.2 -> 6.8 mm mean vertex distance; in betas the fit
    moves the higher components, which shape the body least, by up to 0.1 and the norm barely)."""
    from pipeline.core.body import load_body_model

    demo, take = demo_walk, demo_take
    config = load_config()
    fitted = solve_markers(take, config)
    plain = solve_markers(take, config.replace("solve", shape_fit_steps=0))
    body = load_body_model("default")
    truth = body.shaped_vertices(demo.betas)
    error = lambda r: float(np.linalg.norm(body.shaped_vertices(r.betas) - truth, axis=1).mean())
    assert error(fitted) < error(plain)
    assert np.nanmedian(fitted.residuals) < np.nanmedian(plain.residuals)
