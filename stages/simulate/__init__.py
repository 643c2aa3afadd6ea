"""Simulate: a garment draped on the solved body and animated with it (Warp XPBD cloth, CPU).

    from stages.simulate import run, simulate_garment, build_builtin_garment, procedural_motion
    path = run(take, config)                                    # body.usdc -> garment.usdc
    garment = build_builtin_garment("tshirt", model)            # or load_user_garment("x.obj", model)
    animation = simulate_garment(garment, model, motion, config.simulate)

The kernels live in `warp_kernels.cloth` (constraints) and `warp_kernels.collision` (body and
self collision); this package builds garments, drives the solver and writes the layer.
"""

from .driver import ClothSimulation, GarmentAnimation, SimulationError, simulate_garment
from .garments import BUILTIN_GARMENTS, Garment, GarmentSpec, body_collision_mesh, build_builtin_garment
from .motion import (
    BodyMotion,
    BodySkinner,
    motion_from_body_layer,
    motion_from_bvh,
    procedural_motion,
)
from .stage import GARMENT_NAMES, STAGE_NAME, provenance_for, resolve_garment, run
from .user_garment import GARMENT_SUFFIXES, detect_unit_scale, load_user_garment, place_on_body, read_mesh_file
from .usd_writer import GARMENT_PRIM_PATH, material_params, read_garment_points, write_garment_layer

__all__ = [
    "ClothSimulation",
    "GarmentAnimation",
    "SimulationError",
    "simulate_garment",
    "BUILTIN_GARMENTS",
    "Garment",
    "GarmentSpec",
    "body_collision_mesh",
    "build_builtin_garment",
    "BodyMotion",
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
    "GARMENT_PRIM_PATH",
    "material_params",
    "read_garment_points",
    "write_garment_layer",
]
