"""The solve is a continuous function of its input: markers moved by a micrometre move the result
by a micrometre's worth, not by another basin of the alignment (see `attachments`: interpolated
normals, and each spot kept in its basin: `RegionFaces.closest`)."""

from __future__ import annotations

import dataclasses

import numpy as np


def test_a_micrometre_of_marker_noise_leaves_the_solve_where_it_was(tmp_path):
    """The demo walk (2 s, 60 Hz) solved by the default solve, then again with every marker moved
    by ~1 um: every joint rotation within 1 degree (the network alone moves up to ~0.1), the
    median residual within 0.02 mm. (With face normals for the attachments a joint here turned by
    13 degrees, and one real take's p95 moved by 5 mm under such noise; with every calibration free
    to take the closest spot anew, a wrist bar marker's spot jumped 6 mm across a saddle of the
    skin and the left wrist turned 3.2 degrees.)"""
    import torch

    from pipeline.app.demo import write_demo_take
    from pipeline.core.config import load_config
    from stages.ingest import ingest_file
    from stages.solve.inference import solve_markers
    from warp_kernels.rotations import unitquat_angle

    config = load_config()
    markers = ingest_file(write_demo_take(tmp_path / "demo", fps=60.0, seconds=2.0), config).markers
    moved = dataclasses.replace(markers, positions=markers.positions + np.random.default_rng(1).normal(scale=1e-6, size=markers.positions.shape))
    a, b = solve_markers(markers, config), solve_markers(moved, config)
    angle = np.degrees(unitquat_angle(torch.as_tensor(a.local_rotations), torch.as_tensor(b.local_rotations)).numpy())
    assert angle.max() < 1.0, f"a joint turned {angle.max():.3f} degrees"
    assert abs(np.nanmedian(a.residuals) - np.nanmedian(b.residuals)) * 1000.0 < 0.02
