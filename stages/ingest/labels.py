"""Which points of a recording are markers, whose they are, and which marker set they belong to.

Ignored (and counted, never fatal): unlabelled points (`*12`, empty labels, "Unlabeled 1003"),
model outputs stored as points (Plug-in Gait angles, forces, moments, powers, virtual segment
points and joint centres; everything POINT:ANGLES/FORCES/MOMENTS/POWERS/TYPE_GROUPS lists), and
other subjects' markers when one subject is chosen. A label that names a marker of any known set
is never ignored as a model output.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from pipeline.core.errors import InputError
from pipeline.core.markers import MARKER_SET_NAMES, SET_LABELS, SetMatch, detect_marker_set, match_labels, normalise_label
from pipeline.core.markers.vocabulary import strip_subject_prefix, superset_label

__all__ = [
    "IGNORE_UNLABELLED",
    "IGNORE_MODEL_OUTPUT",
    "IGNORE_OTHER_SUBJECT",
    "LabelSelection",
    "select_markers",
    "is_unlabelled",
    "is_model_output",
    "choose_marker_set",
]

IGNORE_UNLABELLED = "unlabelled"
IGNORE_MODEL_OUTPUT = "model output"
IGNORE_OTHER_SUBJECT = "other subject"

_UNLABELLED = re.compile(r"^(\*\s*\d*|unlabel+ed\b.*|unnamed\b.*|unknown\s*\d*)$", re.IGNORECASE)
_MODEL_SUFFIX = re.compile(r"(ANGLES?|FORCES?|MOMENTS?|POWERS?|REACTIONS?)$", re.IGNORECASE)
# Plug-in Gait virtual points: segment origin (O) and its anterior/lateral/proximal axis points.
_PIG_SEGMENTS = ("PEL", "HED", "TRX", "CSP") + tuple(
    f"{side}{seg}" for side in "LR" for seg in ("FE", "TI", "FO", "TO", "CL", "HU", "RA", "HN")
)
_PIG_VIRTUAL = frozenset(f"{seg}{axis}" for seg in _PIG_SEGMENTS for axis in "OALP")
_JOINT_CENTRES = frozenset(f"{side}{joint}JC" for side in "LR" for joint in ("H", "K", "A", "S", "E", "W"))
_MODEL_NAMES = frozenset({"CENTREOFMASS", "CENTREOFMASSFLOOR", "CENTEROFMASS", "CENTEROFMASSFLOOR", "COM", "COMFLOOR"})


def is_unlabelled(label: str) -> bool:
    """`""`, `*12`, `Unlabeled 1003`, ...: a point the recording software never named."""
    _, bare = strip_subject_prefix(label)
    return not bare or bool(_UNLABELLED.match(bare))


def is_model_output(label: str, declared: frozenset[str] = frozenset()) -> bool:
    """Whether a label is a modelled quantity stored as a point, not a marker."""
    if label in declared or strip_subject_prefix(label)[1] in declared:
        return True
    if superset_label(label) is not None:
        return False
    bare = normalise_label(label)
    return bool(_MODEL_SUFFIX.search(bare)) or bare in _PIG_VIRTUAL or bare in _JOINT_CENTRES or bare in _MODEL_NAMES


@dataclass(frozen=True)
class LabelSelection:
    """The recording's points split into marker candidates and ignored points.

    Attributes:
        candidates: indices of the points that may be markers, in file order.
        ignored: reason -> raw labels (file order).
        subject: the chosen subject ("" when the labels carry no prefix).
        subjects: every subject prefix among the marker candidates before choosing.
    """

    candidates: tuple[int, ...]
    ignored: dict[str, list[str]] = field(default_factory=dict)
    subject: str = ""
    subjects: tuple[str, ...] = ()

    @property
    def ignored_count(self) -> int:
        return sum(len(v) for v in self.ignored.values())


def select_markers(
    labels: Sequence[str], declared_outputs: frozenset[str], *, subject: str, source: Path
) -> LabelSelection:
    """Split labels into marker candidates and ignored points; pick the subject.

    Several subject prefixes and no `subject` chosen is an InputError listing them; so is a
    chosen subject the file does not have (when the file has prefixes at all).
    """
    ignored: dict[str, list[str]] = {}
    markers: list[int] = []
    for i, label in enumerate(labels):
        if is_unlabelled(label):
            ignored.setdefault(IGNORE_UNLABELLED, []).append(label)
        elif is_model_output(label, declared_outputs):
            ignored.setdefault(IGNORE_MODEL_OUTPUT, []).append(label)
        else:
            markers.append(i)
    prefixes = [strip_subject_prefix(labels[i])[0] for i in markers]
    subjects = tuple(dict.fromkeys(p for p in prefixes if p))
    chosen = subject.strip()
    if chosen:
        by_fold = {s.casefold(): s for s in subjects}
        if subjects and chosen.casefold() not in by_fold:
            raise InputError(f"{source}: no subject {chosen!r} in the file; subjects: {', '.join(subjects)}")
        chosen = by_fold.get(chosen.casefold(), chosen)
    elif len(subjects) > 1:
        raise InputError(
            f"{source}: {len(subjects)} subjects in the file ({', '.join(subjects)}); choose one with --subject NAME"
        )
    elif subjects:
        chosen = subjects[0]
    candidates = []
    for i, prefix in zip(markers, prefixes, strict=True):
        if len(subjects) > 1 and prefix != chosen:
            ignored.setdefault(IGNORE_OTHER_SUBJECT, []).append(labels[i])
        else:
            candidates.append(i)
    return LabelSelection(tuple(candidates), ignored, chosen, subjects)


def choose_marker_set(
    labels: Sequence[str], set_name: str, *, min_share: float, min_mapped: int, source: Path
) -> SetMatch:
    """Map labels onto `set_name`, or detect the set when it is "auto".

    Raises InputError naming the file when the set is unknown, no set fits, or fewer than
    `min_mapped` labels map (the message shows the first few labels).
    """
    sample = ", ".join(list(labels)[:8]) + (", ..." if len(labels) > 8 else "")
    if not labels:
        raise InputError(f"{source}: no marker labels (every point is unlabelled or a model output)")
    if set_name == "auto":
        try:
            match = detect_marker_set(labels, min_share=min_share)
        except InputError:
            best = max((match_labels(labels, name) for name in SET_LABELS), key=lambda m: len(m.mapped))
            if not best.mapped:
                raise InputError(
                    f"{source}: no marker label maps to a known marker set ({len(labels)} labels); first labels: {sample}"
                ) from None
            raise InputError(
                f"{source}: too few labels map to a known marker set (best {best.set_name}: {len(best.mapped)} "
                f"of {len(labels)}, need {min_share:.0%}; use --marker-set to force one); first labels: {sample}"
            ) from None
    elif set_name in MARKER_SET_NAMES:
        match = match_labels(labels, set_name)
    else:
        raise InputError(f"unknown marker set {set_name!r}; known: auto, {', '.join(MARKER_SET_NAMES)}")
    if len(match.mapped) < max(min_mapped, 1):
        raise InputError(
            f"{source}: only {len(match.mapped)} of {len(labels)} labels map to marker set {match.set_name} "
            f"(need {max(min_mapped, 1)}); first labels: {sample}"
        )
    return match
