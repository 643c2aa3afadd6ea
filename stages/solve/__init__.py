"""Solve: DeepMurf (Madadi et al., IJCV 2021) - markers -> SMPL-layout body pose and shape.

    from stages.solve import run, solve_markers, SolveResult
    path = run(take, config)                          # markers.usdc -> body.usdc + metrics "solve"
    result = solve_markers(marker_data, config)       # no files: a SolveResult

Modules: `network` (DAE, ATN, cascade), `losses` (Eq. 1-7), `limits` (joint-limit table, L_phi
bounds), `body` (the body + layout as torch tensors over the Warp kernels), `procrustes`,
`model` (objective), `synthetic` (SURREAL-style data), `training` / `recipe` (pipeline train),
`inference` (take-level shape, smoothing, refinement), `attachments` (residuals), `evaluation`
/ `report` (pipeline eval), `weights` (files), `stage` (the stage entry). Torch and pxr load lazily.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["STAGE_NAME", "SolveResult", "provenance_for", "run", "solve_markers"]

STAGE_NAME = "solve"

_HOME = {"run": "stage", "provenance_for": "stage", "solve_markers": "stage", "SolveResult": "result"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
