"""Fixtures of the Warp kernel tests: synthetic SMPL-layout bodies, the default body, inf-filled outputs."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from pipeline.core.body import BodyModel, load_body_model
from pipeline.core.body.loaders import DEFAULT_MODEL_PATH

# the test modules import their helpers as `wk_testing`, whatever pytest's import mode
sys.path.insert(0, str(Path(__file__).resolve().parent))
from wk_testing import make_synthetic_model  # noqa: E402


@pytest.fixture(autouse=True)
def inf_filled_outputs():
    """Every bridge output starts as inf, so entries a kernel does not write show up."""
    from warp_kernels import _common

    old = _common.set_output_fill(math.inf)
    yield
    _common.set_output_fill(old)


@pytest.fixture(scope="session")
def synthetic_model() -> BodyModel:
    return make_synthetic_model()


@pytest.fixture(scope="session")
def synthetic_model_with_posedirs() -> BodyModel:
    return make_synthetic_model(pose_correctives=True, seed=1)


@pytest.fixture(scope="session")
def default_model() -> BodyModel:
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip(f"default body {DEFAULT_MODEL_PATH} not built yet")
    return load_body_model("default")
