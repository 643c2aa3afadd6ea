"""Marker label vocabulary: the shipped marker sets, synonyms and vendor aliases.

Labels in files are normalised by `normalise_label` (subject prefix stripped, upper case, vendor
alias applied) and then resolved against one marker set by `resolve_label`, which also accepts the
set-internal synonyms (MoSh's LIWR for Plug-in Gait's LWRA, ...). `superset_label` maps a label
of any set to the canonical name of its anatomical location in the union of all sets.
"""

from __future__ import annotations

import re
from typing import Iterable

__all__ = [
    "MARKER_SET_NAMES",
    "SET_LABELS",
    "SYNONYM_GROUPS",
    "VENDOR_ALIASES",
    "SUPERSET_LABELS",
    "strip_subject_prefix",
    "normalise_label",
    "resolve_label",
    "superset_label",
    "mirror_label",
]


def _sided(*names: str) -> tuple[str, ...]:
    """`("FHD",)` -> `("LFHD", "RFHD")`: left first, then right."""
    return tuple(f"{side}{n}" for n in names for side in "LR")


_CMU41 = (
    "LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAC",
    *_sided("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN"),
    *_sided("FWT", "BWT", "THI", "KNE", "SHN", "ANK", "HEE", "TOE", "MT5"),
)

_PIG39 = (
    "LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAK",
    *_sided("SHO", "UPA", "ELB", "FRM", "WRA", "WRB", "FIN"),
    *_sided("ASI", "PSI", "THI", "KNE", "TIB", "ANK", "HEE", "TOE"),
)

# The MoSh / SSM / MoVi vocabulary: real 67-marker layouts draw a subset of these.
_MOSH = (
    "LFHD", "RFHD", "LBHD", "RBHD", "ARIEL", "LCHEECK", "RCHEECK",
    "C7", "T8", "T10", "CLAV", "STRN", "MBLLY", "MFWT", "MBWT",
    *_sided("SCAP", "BAK", "BUST", "BUSTLO", "BLLY", "NWST", "BUM", "SHO", "BSH"),
    *_sided("FWT", "BWT"),
    *_sided("UPA", "BCEP", "ELB", "ELBIN", "FRM", "FRM2", "FRM2IN", "RSTBEEF", "IWR", "OWR", "FIN", "THMB"),
    *_sided("THI", "FTHI", "FTHIIN", "KNE", "KNI", "SHIN", "SHNIN", "TIBIN", "ANK", "HEE", "TOE", "MT1", "MT5"),
)

SET_LABELS: dict[str, tuple[str, ...]] = {"cmu41": _CMU41, "pig39": _PIG39, "mosh": _MOSH}
"""Labels of each shipped set, as they appear in that set's files."""

# Labels naming the same anatomical location; the first is the canonical superset name.
SYNONYM_GROUPS: tuple[tuple[str, ...], ...] = tuple(
    group
    for side in "LR"
    for group in (
        (f"{side}ASI", f"{side}FWT"),
        (f"{side}PSI", f"{side}BWT"),
        (f"{side}WRA", f"{side}IWR"),
        (f"{side}WRB", f"{side}OWR"),
        (f"{side}KNI", f"{side}KNEIN"),
        # CMU's RBAC sits on the middle of the scapula, as MoSh's RSCAP does.
        (f"{side}SCAP", f"{side}BAC"),
    )
)

# Plug-in Gait's RBAK is the scapula asymmetry marker (CMU's RBAC), not MoSh's upper-back RBAK.
_SET_SPECIFIC_SUPERSET = {("pig39", "RBAK"): "RSCAP", ("pig39", "LBAK"): "LSCAP"}

_GROUP_OF: dict[str, tuple[str, ...]] = {label: group for group in SYNONYM_GROUPS for label in group}


def _canonical(label: str) -> str:
    group = _GROUP_OF.get(label)
    return group[0] if group else label


SUPERSET_LABELS: tuple[str, ...] = tuple(
    dict.fromkeys(
        _SET_SPECIFIC_SUPERSET.get((name, label), _canonical(label))
        for name, labels in SET_LABELS.items()
        for label in labels
    )
)
"""Union of all sets with synonyms merged (canonical names)."""

MARKER_SET_NAMES: tuple[str, ...] = (*SET_LABELS, "superset")

# Vendor label -> standard label (upper case keys). Qualisys names follow anatomical
# abbreviations (ISB style); Vicon/others use a few spelling variants.
VENDOR_ALIASES: dict[str, str] = {
    # Qualisys (sports / gait marker sets)
    "L_IAS": "LASI", "R_IAS": "RASI", "L_IPS": "LPSI", "R_IPS": "RPSI",
    "SNJ": "CLAV", "SXS": "STRN", "CV7": "C7", "TV8": "T8", "TV10": "T10",
    "L_SCAP": "LSCAP", "R_SCAP": "RSCAP",
    "L_HDF": "LFHD", "R_HDF": "RFHD", "L_HDB": "LBHD", "R_HDB": "RBHD",
    "L_SAJ": "LSHO", "R_SAJ": "RSHO",
    "L_HLE": "LELB", "R_HLE": "RELB", "L_HME": "LELBIN", "R_HME": "RELBIN",
    "L_RSP": "LWRA", "R_RSP": "RWRA", "L_UHE": "LWRB", "R_UHE": "RWRB",
    "L_HM2": "LFIN", "R_HM2": "RFIN",
    "L_FLE": "LKNE", "R_FLE": "RKNE", "L_FME": "LKNI", "R_FME": "RKNI",
    "L_FAL": "LANK", "R_FAL": "RANK", "L_FCC": "LHEE", "R_FCC": "RHEE",
    "L_FM1": "LMT1", "R_FM1": "RMT1", "L_FM5": "LMT5", "R_FM5": "RMT5",
    "L_FM2": "LTOE", "R_FM2": "RTOE",
    # Spelling variants seen in Vicon / Motion Analysis / MoSh exports
    "LKNEE": "LKNE", "RKNEE": "RKNE", "LANKLE": "LANK", "RANKLE": "RANK",
    "LHEEL": "LHEE", "RHEEL": "RHEE", "LELBOW": "LELB", "RELBOW": "RELB",
    "LSHOULDER": "LSHO", "RSHOULDER": "RSHO", "LWRIST": "LWRA", "RWRIST": "RWRA",
    "LKNEEIN": "LKNI", "RKNEEIN": "RKNI", "LELBOWIN": "LELBIN", "RELBOWIN": "RELBIN",
    "STERNUM": "STRN", "STER": "STRN", "CLAVICLE": "CLAV", "C7_": "C7",
    "LTHUMB": "LTHMB", "RTHUMB": "RTHMB", "LCHEEK": "LCHEECK", "RCHEEK": "RCHEECK",
    "LSHINE": "LSHIN", "RSHINE": "RSHIN",
}

_PREFIX = re.compile(r"^.*[:|]")


def strip_subject_prefix(label: str) -> tuple[str, str]:
    """`"Derrick:LASI"` -> `("Derrick", "LASI")`; no prefix -> `("", label)`."""
    label = label.strip()
    match = _PREFIX.match(label)
    if not match:
        return "", label
    return match.group(0)[:-1].strip(), label[match.end():].strip()


def normalise_label(label: str) -> str:
    """Subject prefix stripped, upper case, vendor alias applied."""
    _, bare = strip_subject_prefix(label)
    bare = bare.upper().replace(" ", "")
    return VENDOR_ALIASES.get(bare, bare)


def resolve_label(label: str, set_name: str) -> str | None:
    """The label of set `set_name` that `label` (raw, from a file) names, or None."""
    std = normalise_label(label)
    if set_name == "superset":
        return superset_label(std)
    labels = SET_LABELS[set_name]
    if std in labels:
        return std
    for mate in _GROUP_OF.get(std, ()):
        if mate in labels:
            return mate
    return None


def superset_label(label: str, set_name: str | None = None) -> str | None:
    """Canonical superset name of a (normalised) label, read as a label of `set_name` if given."""
    std = normalise_label(label)
    if set_name is not None and (set_name, std) in _SET_SPECIFIC_SUPERSET:
        return _SET_SPECIFIC_SUPERSET[(set_name, std)]
    canonical = _canonical(std)
    return canonical if canonical in SUPERSET_LABELS else None


def mirror_label(label: str) -> str:
    """Left <-> right counterpart (`LASI` <-> `RASI`); midline labels map to themselves."""
    if label[:1] == "L" and ("R" + label[1:]) in _ALL_LABELS:
        return "R" + label[1:]
    if label[:1] == "R" and ("L" + label[1:]) in _ALL_LABELS:
        return "L" + label[1:]
    return label


_ALL_LABELS: frozenset[str] = frozenset(
    label for labels in SET_LABELS.values() for label in labels
) | frozenset(SUPERSET_LABELS)


def labels_of(names: Iterable[str]) -> list[str]:
    return [normalise_label(n) for n in names]
