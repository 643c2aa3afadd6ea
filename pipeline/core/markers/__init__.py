"""Marker sets: label vocabulary, aliases, detection and patch layouts on the body model."""

from .detect import SetMatch, detect_marker_set, match_labels
from .vocabulary import (
    MARKER_SET_NAMES,
    SET_LABELS,
    SUPERSET_LABELS,
    mirror_label,
    normalise_label,
    resolve_label,
    strip_subject_prefix,
    superset_label,
)

__all__ = [
    "MARKER_SET_NAMES",
    "SET_LABELS",
    "SUPERSET_LABELS",
    "SetMatch",
    "detect_marker_set",
    "match_labels",
    "mirror_label",
    "normalise_label",
    "resolve_label",
    "strip_subject_prefix",
    "superset_label",
]
