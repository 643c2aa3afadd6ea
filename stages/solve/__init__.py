"""Solve: DeepMurf (Madadi et al., IJCV 2021) - markers -> SMPL-layout body pose and shape.

    from stages.solve import STAGE                    # markers.usdc -> body.usdc + metrics "solve"
    from stages.solve.inference import solve_markers  # no files: a SolvedTake
    result = solve_markers(marker_data, config)

Modules: `network` (DAE, ATN, cascade), `losses` (Eq. 1-7), `limits` (joint-limit table, L_phi
bounds), `body` (the body + layout as torch tensors over the Warp kernels), `procrustes`,
`model` (objective), `layouts` (marker-set masks), `synthetic` (SURREAL-style data), `training` /
`recipe` (pipeline train), `inference` (take-level shape, smoothing, refinement, `solve_markers`),
`attachments` (residuals), `evaluation` / `report` (pipeline eval), `weights` (files and the
per-process cache), `stage` (the stage entry). Torch loads with `stage`'s run, not on import.
"""

from .stage import STAGE, STAGE_NAME

__all__ = ["STAGE", "STAGE_NAME"]
