"""Shared fixtures. Helpers importable by test modules live in `testdata.py` (tests/ is on the path)."""

from __future__ import annotations

from pathlib import Path

import pytest

from testdata import SHARED_DATA


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"needs the real reference data in {SHARED_DATA} (absent)")
    return SHARED_DATA
