"""The pipeline's stages in run order: the one list the runner chains.

A new stage is a package under `stages/` whose `__init__.py` exports a `StageDef` as `STAGE`
(see `pipeline.core.stage`), added here; the runner needs no change.
"""

from __future__ import annotations

from pipeline.core.stage import StageDef
from stages.ingest import STAGE as INGEST
from stages.retarget import STAGE as RETARGET
from stages.simulate import STAGE as SIMULATE
from stages.solve import STAGE as SOLVE

__all__ = ["STAGES", "STAGE_NAMES"]

STAGES: tuple[StageDef, ...] = (INGEST, SOLVE, SIMULATE, RETARGET)
STAGE_NAMES: tuple[str, ...] = tuple(s.name for s in STAGES)
