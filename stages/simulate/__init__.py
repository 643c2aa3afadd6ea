"""Simulate: a garment draped on the solved body and animated with it (Warp XPBD cloth, CPU).

    from stages.simulate import STAGE, simulate_garment, build_builtin_garment, procedural_motion
    [path] = STAGE.run(take, config, progress)                  # body.usdc -> garment.usdc
    garment = build_builtin_garment("tshirt", model)            # or load_user_garment("x.obj", model)
    animation = simulate_garment(garment, model, motion, config.simulate)

The kernels live in `warp_kernels.cloth` (constraints) and `warp_kernels.collision` (body collision) and `warp_kernels.self_collision`; this package builds garments and drives the solver; the garment layer is
written and read by `usd_out.garment`. `differentiable.py` gives gradients of a simulation with
respect to the material and size (`warp_kernels.cloth_grad` on a Warp tape), `fit.py` fits them to a
target drape (`fit_target.py` reads it): `pipeline garment fit`.
"""

from .driver import ClothSimulation, SimulatedGarment, SimulationError, simulate_garment
from .garments import BUILTIN_GARMENTS, Garment, GarmentSpec, body_collision_mesh, build_builtin_garment, offset_garment
from .motion import (
    DrivingMotion,
    BodySkinner,
    motion_from_body_layer,
    motion_from_bvh,
    procedural_motion,
)
from .stage import STAGE, GARMENT_NAMES, STAGE_NAME, provenance_for, resolve_garment, run
from .user_garment import GARMENT_SUFFIXES, detect_unit_scale, load_user_garment, place_on_body, read_mesh_file

__all__ = [
    "STAGE",
    "ClothSimulation",
    "SimulatedGarment",
    "SimulationError",
    "simulate_garment",
    "BUILTIN_GARMENTS",
    "Garment",
    "GarmentSpec",
    "body_collision_mesh",
    "build_builtin_garment",
    "offset_garment",
    "DrivingMotion",
    "BodySkinner",
    "motion_from_body_layer",
    "motion_from_bvh",
    "procedural_motion",
    "GARMENT_NAMES",
    "STAGE_NAME",
    "provenance_for",
    "resolve_garment",
    "run",
    "GARMENT_SUFFIXES",
    "detect_unit_scale",
    "load_user_garment",
    "place_on_body",
    "read_mesh_file",
]
