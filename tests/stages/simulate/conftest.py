"""Fixtures of the simulate stage tests: the default body, small built-in garments (cached), and a
writer of body layers (what the solve stage hands to the simulate stage)."""

from __future__ import annotations

import numpy as np
import pytest
from testdata import shared_file

SMALL_VERTICES = 700
"""Vertex count of the garments the tests simulate (small: tests stay fast)."""


@pytest.fixture(scope="session")
def small_vertices() -> int:
    return SMALL_VERTICES


@pytest.fixture(scope="session")
def body_model():
    from pipeline.core.body import load_body_model

    return load_body_model("default")


@pytest.fixture(scope="session")
def small_tshirt(body_model):
    from stages.simulate import build_builtin_garment

    return build_builtin_garment("tshirt", body_model, vertex_count=SMALL_VERTICES)


@pytest.fixture(scope="session")
def fast_config():
    """The repository's [simulate] defaults with a shorter pre-roll."""
    from pipeline.core.config import SimulateConfig

    return SimulateConfig(settle_time=0.4, blend_time=0.3)


@pytest.fixture
def shared_path():
    """`shared_path("bvh/x.bvh")`: a file of ../shared/data, or skip naming it (`testdata.shared_file`)."""
    return shared_file


@pytest.fixture(scope="session")
def write_body_layer():
    """write(path, model, rotations (F, 24, 4) xyzw, translation (F, 3), fps) -> the body layer."""

    def write(path, model, rotations, translation, fps=30.0):
        from usd_out.body import SolvedBody, write_body_layer as write_layer
        from usd_out.stage import Provenance

        result = SolvedBody(
            betas=np.zeros(model.shape_count), local_rotations=np.asarray(rotations, np.float64),
            translation=np.asarray(translation, np.float64), fps=fps,
            frame_numbers=np.arange(len(rotations), dtype=np.int64),
        )
        return write_layer(path, result, Provenance(stage="solve"), model=model)

    return write
