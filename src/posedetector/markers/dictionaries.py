"""The predefined marker dictionaries, derived from OpenCV itself.

The original system kept a hand-written table with copy-paste bugs (wrong id ranges,
duplicated names); here every number comes from ``cv2.aruco`` at import time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np

from posedetector.errors import InputError

# Names exactly as OpenCV spells them; order is the original's menu order plus MIP_36h12.
DICTIONARY_NAMES: tuple[str, ...] = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
    "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
    "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL",
    "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11",
    "DICT_ARUCO_MIP_36h12",
)  # fmt: skip


@dataclass(frozen=True)
class DictionaryInfo:
    """One predefined dictionary: ``bits`` is the side of the code grid (without the black border)."""

    name: str
    constant: int
    bits: int
    num_ids: int
    max_correction_bits: int

    @property
    def id_range(self) -> str:
        return f"0..{self.num_ids - 1}"


@cache
def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV dictionary object for ``name`` (cached: building one costs ~1 ms)."""
    return cv2.aruco.getPredefinedDictionary(info(name).constant)


@cache
def marker_cells(name: str, marker_id: int) -> np.ndarray:
    """The marker's cells, black border included, as a read-only (bits + 2) square of 0 (black) and
    1 (white), rows from the top of the printed marker."""
    bits = info(name).bits + 2
    k = 8
    img = cv2.aruco.generateImageMarker(
        get_dictionary(name), check_id(name, marker_id), bits * k, borderBits=1
    )
    cells = (img[k // 2 :: k, k // 2 :: k] > 127).astype(np.uint8)
    cells.setflags(write=False)
    return cells


@cache
def _table() -> dict[str, DictionaryInfo]:
    table = {}
    for name in DICTIONARY_NAMES:
        constant = int(getattr(cv2.aruco, name))
        d = cv2.aruco.getPredefinedDictionary(constant)
        table[name] = DictionaryInfo(
            name=name,
            constant=constant,
            bits=int(d.markerSize),
            num_ids=int(d.bytesList.shape[0]),
            max_correction_bits=int(d.maxCorrectionBits),
        )
    return table


def all_dictionaries() -> list[DictionaryInfo]:
    return list(_table().values())


def info(name: str) -> DictionaryInfo:
    """Look a dictionary up by its OpenCV name; an unknown name lists the valid ones."""
    table = _table()
    if name in table:
        return table[name]
    # Be forgiving about case and a missing DICT_ prefix, but never guess between two names.
    wanted = name.upper() if name.upper().startswith("DICT_") else "DICT_" + name.upper()
    matches = [n for n in table if n.upper() == wanted]
    if len(matches) == 1:
        return table[matches[0]]
    raise InputError(f"unknown dictionary {name!r}; valid names: {', '.join(table)}")


def check_id(name: str, marker_id: int) -> int:
    """Return ``marker_id`` if the dictionary has it, else raise an error naming the range."""
    d = info(name)
    if not 0 <= marker_id < d.num_ids:
        raise InputError(f"id {marker_id} is out of range for {d.name}: valid ids are {d.id_range}")
    return marker_id


def parse_ids(spec: str, name: str) -> list[int]:
    """Parse ``"0-9,12"`` into sorted unique ids, each checked against the dictionary."""
    ids: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo_s, hi_s = part.split("-", 1)
                lo, hi = int(lo_s), int(hi_s)
                if hi < lo:
                    raise InputError(f"bad id range {part!r}: {hi} is below {lo}")
                for end in (lo, hi):  # before the range is built, so 0-99999999999 builds nothing
                    check_id(name, end)
                ids.update(range(lo, hi + 1))
            else:
                ids.add(int(part))
        except ValueError:
            raise InputError(f"bad id list {spec!r}: expected ids like '0-9,12'") from None
    if not ids:
        raise InputError(f"bad id list {spec!r}: no ids in it")
    for i in sorted(ids):
        check_id(name, i)
    return sorted(ids)
