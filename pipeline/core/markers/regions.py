"""Body regions of markers: which part of the body a label watches, and which parts a take leaves unseen.

    regions = marker_regions(layout, model)              # {"LFHD": "head", "LWRA": "left arm", ...}
    unseen = unseen_regions(labels, observed, regions)   # ["left arm", ...]: no marker seen at all

A marker's region is that of the joint that moves its layout patch most (the largest summed
skinning weight over the patch's vertices). A region the layout covers but whose markers are
never observed in a take is solved from the network's prior alone: a pose there is a guess.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..body.model import BodyModel
from .layout import MarkerLayout

__all__ = ["BODY_REGIONS", "marker_regions", "unseen_regions"]

BODY_REGIONS: dict[str, tuple[str, ...]] = {
    "head": ("neck", "head"),
    "torso": ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar"),
    "left arm": ("left_shoulder", "left_elbow", "left_wrist", "left_hand"),
    "right arm": ("right_shoulder", "right_elbow", "right_wrist", "right_hand"),
    "left leg": ("left_hip", "left_knee", "left_ankle", "left_foot"),
    "right leg": ("right_hip", "right_knee", "right_ankle", "right_foot"),
}
"""The body's regions by the SMPL joints that move them."""

_REGION_OF_JOINT = {joint: region for region, joints in BODY_REGIONS.items() for joint in joints}


def marker_regions(layout: MarkerLayout, model: BodyModel) -> dict[str, str]:
    """{label: region} for every label of `layout` on `model`."""
    weights = np.asarray(model.weights)
    out = {}
    for label, patch in zip(layout.labels, layout.patches):
        joint = model.joint_names[int(weights[np.asarray(patch)].sum(0).argmax())]
        out[label] = _REGION_OF_JOINT.get(joint, "torso")
    return out


def unseen_regions(labels: Sequence[str], observed: np.ndarray, regions: Mapping[str, str]) -> list[str]:
    """Regions (in `BODY_REGIONS` order) that the layout's markers cover but where no marker of the
    take is observed in any frame (absent from the file or always missing). `observed` is (F, M)
    bool over `labels`; labels `regions` lacks are ignored."""
    seen = np.asarray(observed, dtype=bool).any(axis=0) if len(observed) else np.zeros(len(labels), bool)
    watched = {regions[l] for l, s in zip(labels, seen) if s and l in regions}
    covered = set(regions.values())
    return [r for r in BODY_REGIONS if r in covered and r not in watched]
