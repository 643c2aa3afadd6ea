"""The marker layouts the solve networks train and are evaluated on, as masks over a network's labels.

    masks = standard_set_masks(SUPERSET_LABELS)        # {"cmu41": (M,) bool, "pig39", "mosh", "mosh67"}
    trained_layout_masks(SUPERSET_LABELS, "mosh")      # the layouts a mosh network trains on
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.core.markers.layout import set_labels_to_superset
from pipeline.core.markers.vocabulary import SET_LABELS

__all__ = ["EVAL_LABELS_MOSH67", "TRAINED_LAYOUTS", "set_mask", "standard_set_masks", "trained_layout_masks"]

# 67 of the 87 MoSh-vocabulary labels (the real 67-marker layouts of this family are subsets of
# the vocabulary too; these drop the face, T8, the midline belly/waist markers and the second
# medial forearm / shin / lower-leg markers).
_MOSH_DROPPED_FOR_67 = (
    "LCHEECK", "RCHEECK", "T8", "MFWT", "MBWT", "MBLLY", "LBLLY", "RBLLY", "LBUSTLO", "RBUSTLO",
    "LFRM2IN", "RFRM2IN", "LRSTBEEF", "RRSTBEEF", "LTIBIN", "RTIBIN", "LSHNIN", "RSHNIN", "LNWST", "RNWST",
)  # fmt: skip
EVAL_LABELS_MOSH67: tuple[str, ...] = tuple(l for l in SET_LABELS["mosh"] if l not in _MOSH_DROPPED_FOR_67)


def set_mask(superset_labels: Sequence[str], set_name: str, labels: Sequence[str] | None = None) -> np.ndarray:
    """(M,) bool over `superset_labels`: the labels of `set_name` (or only `labels` of that set)."""
    to_super = set_labels_to_superset(set_name)
    chosen = {to_super[l] for l in (labels if labels is not None else to_super)}
    return np.array([l in chosen for l in superset_labels])


def standard_set_masks(superset_labels: Sequence[str]) -> dict[str, np.ndarray]:
    """Masks of the shipped sets over the superset: cmu41, pig39, mosh (87), mosh67."""
    return {
        "cmu41": set_mask(superset_labels, "cmu41"),
        "pig39": set_mask(superset_labels, "pig39"),
        "mosh": set_mask(superset_labels, "mosh"),
        "mosh67": set_mask(superset_labels, "mosh", EVAL_LABELS_MOSH67),
    }


TRAINED_LAYOUTS: dict[str, tuple[str, ...]] = {
    "superset": ("cmu41", "pig39", "mosh", "mosh67"),
    "mosh": ("mosh", "mosh67"),  # the real 67-marker layouts of the family too, not only all 87
}
"""The layouts (`standard_set_masks` names) whose synthetic frames train a network of a marker set;
a set not listed trains on its own labels only."""


def trained_layout_masks(network_labels: Sequence[str], marker_set: str) -> dict[str, np.ndarray]:
    """Masks over `network_labels` of the layouts a `marker_set` network trains on (`TRAINED_LAYOUTS`)."""
    if marker_set not in TRAINED_LAYOUTS:
        return {marker_set: np.ones(len(network_labels), dtype=bool)}
    masks = standard_set_masks(network_labels)
    return {name: masks[name] for name in TRAINED_LAYOUTS[marker_set]}
