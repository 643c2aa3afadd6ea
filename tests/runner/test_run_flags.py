"""`pipeline run` flags that map onto config keys."""

import pytest

from pipeline.app.cli import build_parser
from pipeline.app.cli.run import run_config
from pipeline.core.config import Config
from pipeline.core.errors import InputError


def _args(*argv):
    return build_parser().parse_args(["run", "take.c3d", *argv])


def test_refine_sets_the_solve_steps():
    """Map --refine N onto [solve] refine_steps and leave it alone without the flag."""
    assert run_config(_args("--refine", "25"), Config()).solve.refine_steps == 25
    assert run_config(_args(), Config()).solve.refine_steps == Config().solve.refine_steps


def test_refine_and_ingest_flags_combine():
    """Apply ingest flags together with --refine."""
    config = run_config(_args("--refine", "3", "--up", "z", "--frames", "1:120"), Config())
    assert (config.solve.refine_steps, config.ingest.up, config.ingest.frames) == (3, "z", "1:120")


def test_negative_refine_is_bad_input():
    """Reject a negative step count naming the flag."""
    with pytest.raises(InputError, match="--refine -2"):
        run_config(_args("--refine", "-2"), Config())
