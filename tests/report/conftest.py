"""Fixtures of the report tests: a synthetic take folder, its report, headless Chromium."""

from __future__ import annotations

from pathlib import Path

import pytest

from report.synthetic import install_chromium, make_take


@pytest.fixture(scope="session")
def synthetic_take(tmp_path_factory) -> Path:
    """A complete synthetic take folder (shared by the tests: do not modify it)."""
    return make_take(tmp_path_factory.mktemp("takes") / "synthetic_walk")


@pytest.fixture(scope="session")
def synthetic_report(synthetic_take, tmp_path_factory) -> Path:
    """report.html of a copy of the synthetic take."""
    import shutil

    from pipeline.app.report import write_report

    copy = tmp_path_factory.mktemp("reported") / synthetic_take.name
    shutil.copytree(synthetic_take, copy)
    return write_report(copy)


@pytest.fixture(scope="session")
def chromium() -> str:
    """Path of Debian's chromium (installed here if missing), or skip saying why."""
    path = install_chromium()
    if path is None:
        pytest.skip("headless Chromium unavailable: `apt-get install -y chromium` (Debian package, as root) failed or was not possible")
    return path
