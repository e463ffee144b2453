"""The dictionary table comes from OpenCV; check every entry against independently known facts."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from posedetector import tags
from posedetector.errors import InputError
from posedetector.markers import dictionaries
from test_tags import PT, PX_PER_MM, _detect_corners, _Pdf, _pdf_rects, _rasterize, _svg_page

# name → (bits, ids): the ArUco / AprilTag families' published sizes, not read from OpenCV.
KNOWN = {
    **{f"DICT_{b}X{b}_{n}": (b, n) for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": (5, 1024),
    "DICT_APRILTAG_16h5": (4, 30),
    "DICT_APRILTAG_25h9": (5, 35),
    "DICT_APRILTAG_36h10": (6, 2320),
    "DICT_APRILTAG_36h11": (6, 587),
    "DICT_ARUCO_MIP_36h12": (6, 250),
}


def test_table_has_every_dictionary_with_known_sizes() -> None:
    table = {d.name: d for d in dictionaries.all_dictionaries()}
    assert set(table) == set(KNOWN) and len(table) == 22
    for name, (bits, n) in KNOWN.items():
        d = table[name]
        assert d.constant == getattr(cv2.aruco, name)  # spelled exactly as OpenCV spells it
        assert (d.bits, d.num_ids) == (bits, n), name
        assert d.id_range == f"0..{n - 1}"
    assert len({d.constant for d in table.values()}) == 22  # no duplicated entries


def test_unknown_name_lists_the_valid_ones() -> None:
    with pytest.raises(InputError) as e:
        dictionaries.info("DICT_8X8_50")
    assert all(name in str(e.value) for name in KNOWN)


def test_lenient_spelling_and_id_checks() -> None:
    assert dictionaries.info("6x6_250").name == "DICT_6X6_250"
    assert dictionaries.info("dict_apriltag_36h11").name == "DICT_APRILTAG_36h11"
    assert dictionaries.check_id("DICT_APRILTAG_16h5", 29) == 29
    with pytest.raises(InputError, match=r"0\.\.29"):
        dictionaries.check_id("DICT_APRILTAG_16h5", 30)
    with pytest.raises(InputError, match=r"0\.\.49"):
        dictionaries.check_id("DICT_4X4_50", -1)
    assert dictionaries.parse_ids("0-3, 7,5", "DICT_4X4_50") == [0, 1, 2, 3, 5, 7]
    for bad in ("3-1", "a", "", "1-x"):
        with pytest.raises(InputError):
            dictionaries.parse_ids(bad, "DICT_4X4_50")


@pytest.mark.parametrize("name", list(KNOWN))
def test_svg_and_pdf_sheets_decode_for_every_dictionary(name: str, tmp_path: Path) -> None:
    ids = [0, KNOWN[name][1] - 1]
    svg = tags.write_svg_sheet(tmp_path / "s.svg", name, ids, 40.0)
    assert len(svg) == 1
    _, groups = _svg_page(svg[0])
    img = _rasterize([(*r, 0) for g in groups for r in g["rects"]], 210, 297, PX_PER_MM)
    assert sorted(_detect_corners(img, name)) == ids
    pdf = tags.write_pdf_sheet(tmp_path / "s.pdf", name, ids, 40.0)
    ((box, content),) = _Pdf(pdf.read_bytes()).pages()
    s = PX_PER_MM / PT
    rects = [(x, box[3] - y - h, w, h, 0) for x, y, w, h in _pdf_rects(content)]
    assert sorted(_detect_corners(_rasterize(rects, box[2], box[3], s), name)) == ids
