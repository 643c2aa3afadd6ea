"""Where the project's files are: the shipped assets, the repository defaults, the shared data.

    from pipeline.core.paths import ASSETS_DIR
    ASSETS_DIR / "body_default.npz"
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS_DIR", "REPO_ROOT", "SHARED_DATA_DIR"]

PACKAGE_DIR = Path(__file__).resolve().parents[1]
"""The `pipeline` package folder."""

ASSETS_DIR = PACKAGE_DIR / "assets"
"""The files shipped inside the package: body model, marker layouts, rig, network weights."""

REPO_ROOT = PACKAGE_DIR.parent
"""The checkout (or site-packages) folder holding `pipeline/`; `pipeline.toml` sits here in a checkout."""

SHARED_DATA_DIR = REPO_ROOT.parent / "shared" / "data"
"""The reference recordings beside a checkout (`../shared/data`); absent in an installed copy."""
