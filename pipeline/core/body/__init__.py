"""Body models in the SMPL layout: the shipped default (built from Anny) and users' SMPL / SMPL-H files."""

from .model import SMPL_JOINT_NAMES, SMPL_PARENTS, BodyModel, mirror_joint_name
from .loaders import DEFAULT_MODEL_PATH, load_body_model

__all__ = [
    "SMPL_JOINT_NAMES",
    "SMPL_PARENTS",
    "BodyModel",
    "mirror_joint_name",
    "DEFAULT_MODEL_PATH",
    "load_body_model",
]
