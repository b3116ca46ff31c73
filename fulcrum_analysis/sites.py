"""Biopsy site labels (data_schema/README.md, "Site labels").

Systematic cores are labelled with three letters: side ``R``/``L`` (the patient's right/left),
zone ``B``/``M``/``A`` (base, mid, apex) and ``L``/``M`` (lateral, medial/parasagittal). Targeted
cores are ``T1``, ``T2``, ... in the order they are taken.
"""

from __future__ import annotations

import re
from typing import Literal

from fulcrum_analysis.errors import UnknownSiteError

__all__ = [
    "SYSTEMATIC_SITES",
    "SiteKind",
    "check_site",
    "describe_site",
    "is_systematic",
    "is_targeted",
    "site_kind",
    "site_sort_key",
]

SiteKind = Literal["systematic", "targeted"]

#: The 12 systematic labels, in the usual order of the sextant scheme (right then left,
#: base to apex, lateral before medial).
SYSTEMATIC_SITES: tuple[str, ...] = tuple(
    side + zone + lat for side in "RL" for zone in "BMA" for lat in "LM"
)

_TARGETED = re.compile(r"T[1-9][0-9]*\Z")
_SIDE = {"R": "right", "L": "left"}
_ZONE = {"B": "base", "M": "mid", "A": "apex"}
_LAT = {"L": "lateral", "M": "medial"}


def is_systematic(label: str) -> bool:
    """True for one of the 12 systematic labels."""
    return label in SYSTEMATIC_SITES


def is_targeted(label: str) -> bool:
    """True for a targeted label ``T1``, ``T2``, ..."""
    return _TARGETED.match(label) is not None


def check_site(label: str) -> str:
    """Return ``label`` if it is a valid site label, else raise :class:`UnknownSiteError`."""
    if not isinstance(label, str) or not (is_systematic(label) or is_targeted(label)):
        raise UnknownSiteError(
            f"unknown biopsy site label {label!r}: expected one of "
            f"{' '.join(SYSTEMATIC_SITES)} or a targeted label T1, T2, ..."
        )
    return label


def site_kind(label: str) -> SiteKind:
    """``"systematic"`` or ``"targeted"``; raises :class:`UnknownSiteError` otherwise."""
    check_site(label)
    return "systematic" if is_systematic(label) else "targeted"


def describe_site(label: str) -> str:
    """A human-readable name, e.g. ``"right base lateral"`` or ``"targeted core 2"``."""
    if site_kind(label) == "targeted":
        return f"targeted core {label[1:]}"
    return f"{_SIDE[label[0]]} {_ZONE[label[1]]} {_LAT[label[2]]}"


def site_sort_key(label: str) -> tuple[int, int]:
    """Sort systematic sites in scheme order, then targeted cores by number."""
    if is_systematic(label):
        return (0, SYSTEMATIC_SITES.index(label))
    check_site(label)
    return (1, int(label[1:]))
