"""Automatic marker-set detection from a take's labels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from pipeline.core.errors import InputError
from .vocabulary import SET_LABELS, normalise_label, resolve_label

__all__ = ["SetMatch", "match_labels", "detect_marker_set"]


@dataclass(frozen=True)
class SetMatch:
    """How a take's labels map onto one marker set.

    Attributes:
        set_name: the marker set.
        mapped: raw label -> label of the set, for every label that maps.
        unknown: raw labels that map to nothing in the set (file order).
    """

    set_name: str
    mapped: dict[str, str]
    unknown: tuple[str, ...]

    @property
    def share(self) -> float:
        total = len(self.mapped) + len(self.unknown)
        return len(self.mapped) / total if total else 0.0


def match_labels(labels: Sequence[str], set_name: str) -> SetMatch:
    """Map raw file labels onto `set_name`; the first of duplicate targets wins."""
    mapped: dict[str, str] = {}
    taken: set[str] = set()
    unknown: list[str] = []
    for raw in labels:
        target = resolve_label(raw, set_name)
        if target is None or target in taken:
            unknown.append(raw)
        else:
            mapped[raw] = target
            taken.add(target)
    return SetMatch(set_name, mapped, tuple(unknown))


def detect_marker_set(labels: Sequence[str], *, min_share: float = 0.5) -> SetMatch:
    """The shipped set that the most labels map to (ties: the smaller set, closer fit).

    Raises InputError when no set reaches `min_share` of the labels.
    """
    matches = [match_labels(labels, name) for name in SET_LABELS]
    best = max(matches, key=lambda m: (len(m.mapped), -len(SET_LABELS[m.set_name])))
    if not labels or best.share < min_share:
        sample = ", ".join(normalise_label(l) for l in list(labels)[:8])
        raise InputError(
            f"no marker set fits these labels (best {best.set_name}: {len(best.mapped)} of "
            f"{len(labels)}); first labels: {sample}"
        )
    return best
