"""Where the real reference data lives: ../shared/data beside the repository (CI has it)."""

from __future__ import annotations

from pathlib import Path

import pytest

__all__ = ["REPO_ROOT", "SHARED_DATA", "shared_file"]

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"


def shared_file(relative: str) -> Path:
    """A file (or folder) of ../shared/data, or skip the test naming what is missing."""
    path = SHARED_DATA / relative
    if not path.exists():
        where = f"absent from {SHARED_DATA}" if SHARED_DATA.is_dir() else f"folder {SHARED_DATA} absent"
        pytest.skip(f"needs ../shared/data/{relative} ({where})")
    return path
