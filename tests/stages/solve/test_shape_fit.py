"""The feed-forward shape fit: the take's betas move towards the subject's, the markers fit better."""

from __future__ import annotations

import numpy as np

from pipeline.core.config import load_config
from pipeline.app.demo import make_demo
from pipeline.core.markers.data import MarkerData
from stages.solve.inference import solve_markers


def test_shape_fit_finds_the_subjects_shape():
    """Bring the solved shape closer to the demo subject's than the network's mean shape, and the residual down."""
    demo = make_demo(fps=60.0, seconds=2.0)
    labels = tuple(demo.labels)
    take = MarkerData(labels=labels, raw_labels=labels, positions=demo.markers.astype(np.float32),
                      valid=np.ones(demo.markers.shape[:2], bool), frame_numbers=np.arange(len(demo.markers)),
                      fps=demo.fps, marker_set="cmu41")  # fmt: skip
    config = load_config()
    fitted = solve_markers(take, config)
    plain = solve_markers(take, config.replace("solve", shape_fit_steps=0))
    error = lambda r: float(np.linalg.norm(r.betas - demo.betas))
    assert error(fitted) < error(plain)
    assert np.nanmedian(fitted.residuals) < np.nanmedian(plain.residuals)
