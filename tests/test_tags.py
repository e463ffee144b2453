"""Marker generation: PNGs decode to their id, SVG/PDF sheets have the exact printed size."""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from posedetector import cli, tags
from posedetector.errors import InputError
from posedetector.markers.dictionaries import all_dictionaries, get_dictionary

SVG_NS = "{http://www.w3.org/2000/svg}"
PX_PER_MM = 4.0
PT = 72.0 / 25.4  # pt per mm
Box = tuple[float, float, float, float]  # x, y, w, h


def _detect(img: np.ndarray, name: str) -> list[int]:
    _, ids, _ = cv2.aruco.ArucoDetector(get_dictionary(name)).detectMarkers(img)
    return [] if ids is None else sorted(int(i) for i in ids.ravel())


def _detect_corners(img: np.ndarray, name: str) -> dict[int, np.ndarray]:
    corners, ids, _ = cv2.aruco.ArucoDetector(get_dictionary(name)).detectMarkers(img)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners, strict=True)}


def _rasterize(rects: list[tuple[float, ...]], w: float, h: float, s: float) -> np.ndarray:
    """Paint (x, y, w, h, gray) rectangles, y down, in page units at ``s`` px per unit."""
    img = np.full((round(h * s), round(w * s)), 255, np.uint8)
    for x, y, rw, rh, gray in rects:
        img[round(y * s) : round((y + rh) * s), round(x * s) : round((x + rw) * s)] = gray
    return img


# --------------------------------------------------------------------------- PNG / bits


@pytest.mark.parametrize("d", all_dictionaries(), ids=lambda d: d.name)
def test_png_decodes_to_its_id_for_every_dictionary(d, tmp_path: Path) -> None:
    for marker_id in sorted({0, d.num_ids // 2, d.num_ids - 1}):
        path = tags.write_png(tmp_path / f"{d.name}_{marker_id}.png", d.name, marker_id)
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        assert img is not None
        assert _detect(img, d.name) == [marker_id]


@pytest.mark.parametrize("d", all_dictionaries(), ids=lambda d: d.name)
def test_marker_bits_match_opencv_rendering(d) -> None:
    n = d.bits + 2
    for marker_id in (0, d.num_ids - 1):
        ref = cv2.aruco.generateImageMarker(get_dictionary(d.name), marker_id, n * 10, borderBits=1)
        sampled = (ref[5::10, 5::10] > 127).astype(np.uint8)
        bits = tags.marker_bits(d.name, marker_id)
        assert bits.dtype == np.uint8 and bits.shape == (n, n)
        np.testing.assert_array_equal(bits, sampled)


def test_marker_image_geometry() -> None:
    img = tags.marker_image("DICT_6X6_250", 7, size_px=400)  # 8 cells of 50 px, quiet zone 50 px
    assert img.dtype == np.uint8 and img.shape == (500, 500)
    assert set(np.unique(img)) <= {0, 255}
    dark = np.argwhere(img == 0)
    assert dark.min(axis=0).tolist() == [50, 50] and dark.max(axis=0).tolist() == [449, 449]
    assert (img[:50] == 255).all() and (img[:, 450:] == 255).all()
    # Uneven division (6 cells into 100 px): black square still exactly 100 px, nearest-neighbour cells.
    odd = tags.marker_image("DICT_4X4_50", 3, size_px=100, quiet_zone_cells=2)
    dark = np.argwhere(odd == 0)
    q = round(2 * 100 / 6)
    assert odd.shape == (100 + 2 * q,) * 2
    assert dark.min(axis=0).tolist() == [q, q] and dark.max(axis=0).tolist() == [q + 99, q + 99]
    assert _detect(odd, "DICT_4X4_50") == [3]


def test_marker_image_rejects_bad_sizes() -> None:
    with pytest.raises(InputError, match="at least 8 px"):
        tags.marker_image("DICT_6X6_250", 0, size_px=7)
    with pytest.raises(InputError, match="quiet zone"):
        tags.marker_image("DICT_6X6_250", 0, quiet_zone_cells=-1)
    with pytest.raises(InputError, match=r"0\.\.249"):
        tags.marker_bits("DICT_6X6_250", 250)


# --------------------------------------------------------------------------- SVG


def _svg_page(path: Path) -> tuple[ET.Element, list[dict]]:
    """Root and a list of groups {kind, name, rects [(x, y, w, h)], texts} in mm."""
    root = ET.parse(path).getroot()
    groups = []
    for g in root.iter(f"{SVG_NS}g"):
        groups.append(
            {
                "kind": g.get("class"),
                "name": g.get("data-name"),
                "fill": g.get("fill"),
                "rects": [
                    tuple(float(r.get(k)) for k in ("x", "y", "width", "height"))
                    for r in g.iter(f"{SVG_NS}rect")
                ],
                "texts": [t.text for t in g.iter(f"{SVG_NS}text")],
            }
        )
    return root, groups


def _bbox(rects: list[Box]) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of the union of (x, y, w, h) boxes."""
    return (
        min(r[0] for r in rects),
        min(r[1] for r in rects),
        max(r[0] + r[2] for r in rects),
        max(r[1] + r[3] for r in rects),
    )


def test_svg_sheet_exact_size_ids_labels_and_pages(tmp_path: Path) -> None:
    name, mm, ids = "DICT_6X6_250", 50.0, list(range(12))  # 9 per A4 page -> 2 pages
    paths = tags.write_svg_sheet(tmp_path / "sheet.svg", name, ids, mm, paper="a4")
    assert [p.name for p in paths] == ["sheet_p1.svg", "sheet_p2.svg"]
    found: list[int] = []
    for path in paths:
        root, groups = _svg_page(path)
        assert root.get("width") == "210mm" and root.get("height") == "297mm"
        assert root.get("viewBox") == "0 0 210 297"
        # Rasterize: the page background rect is white, every group is filled black.
        page_rect = root.find(f"{SVG_NS}rect")
        assert page_rect is not None and page_rect.get("fill") == "#ffffff"
        assert all(g["fill"] == "#000000" for g in groups)
        rects = [(*r, 0) for g in groups for r in g["rects"]]
        img = _rasterize(rects, 210, 297, PX_PER_MM)
        corners = _detect_corners(img, name)
        found += corners
        markers = [g for g in groups if g["kind"] == "marker"]
        bars = [g for g in groups if g["kind"] == "scalebar"]
        texts = [t for g in groups for t in g["texts"]]
        assert len(markers) == len(bars) == len(corners) > 0
        for g in markers:
            x0, y0, x1, y1 = _bbox(g["rects"])
            assert abs((x1 - x0) - mm) < 1e-6 and abs((y1 - y0) - mm) < 1e-6
            assert min(x0, y0) >= 10 and x1 <= 200 and y1 <= 287  # printer margins
            marker_id = int(g["name"].rsplit(" ", 1)[1])
            centre = corners[marker_id].mean(axis=0) / PX_PER_MM  # the detected marker is this group
            assert x0 < centre[0] < x1 and y0 < centre[1] < y1
            assert f"{name}  id {marker_id}  50 mm" in texts
        for g in bars:
            x0, _, x1, _ = _bbox(g["rects"])
            assert abs((x1 - x0) - 50.0) < 1e-6
            assert len(g["rects"]) == 7  # the bar and 6 ticks (0, 10, ... 50 mm)
        assert texts.count("50 mm \u2014 measure this to check the printer did not rescale") == len(bars)
    assert sorted(found) == ids


def test_svg_single_page_keeps_given_name_and_letter_size(tmp_path: Path) -> None:
    paths = tags.write_svg_sheet(tmp_path / "one.svg", "DICT_APRILTAG_36h11", [5, 586], 30.0, paper="letter")
    assert paths == [tmp_path / "one.svg"]
    root, groups = _svg_page(paths[0])
    assert root.get("width") == "215.9mm" and root.get("height") == "279.4mm"
    img = _rasterize([(*r, 0) for g in groups for r in g["rects"]], 215.9, 279.4, PX_PER_MM)
    assert _detect(img, "DICT_APRILTAG_36h11") == [5, 586]


def test_sheet_marker_too_large_for_paper() -> None:
    with pytest.raises(InputError, match="does not fit on A4"):
        tags.layout_sheet("DICT_6X6_250", [0], 180.0, "a4")
    with pytest.raises(InputError, match="unknown paper"):
        tags.layout_sheet("DICT_6X6_250", [0], 50.0, "a3")
    with pytest.raises(InputError, match="positive"):
        tags.layout_sheet("DICT_6X6_250", [0], 0.0, "a4")


# --------------------------------------------------------------------------- PDF


class _Pdf:
    """A tiny reader for the PDFs we write: checks the xref table and resolves objects."""

    def __init__(self, data: bytes) -> None:
        assert data.startswith(b"%PDF-1.4\n")
        m = re.search(rb"trailer\s*<<(.*?)>>\s*startxref\s+(\d+)\s+%%EOF\s*$", data, re.S)
        assert m, "trailer / startxref / %%EOF missing"
        self.trailer, xref = m.group(1), int(m.group(2))
        assert data[xref : xref + 5] == b"xref\n"
        head = re.match(rb"xref\n0 (\d+)\n", data[xref:])
        assert head
        count = int(head.group(1))
        assert int(re.search(rb"/Size (\d+)", self.trailer).group(1)) == count
        table = data[xref + head.end() : xref + head.end() + 20 * count]
        entries = [table[i * 20 : (i + 1) * 20] for i in range(count)]
        assert entries[0] == b"0000000000 65535 f \n"
        self.objects: dict[int, bytes] = {}
        for num, entry in enumerate(entries[1:], 1):
            assert re.fullmatch(rb"\d{10} 00000 n \n", entry), entry
            off = int(entry[:10])
            assert data[off:].startswith(b"%d 0 obj\n" % num), f"object {num} not at its xref offset"
            body = data[off + len(b"%d 0 obj\n" % num) :]
            if b"stream\n" in body.split(b"endobj", 1)[0][:200]:
                dict_part, rest = body.split(b"stream\n", 1)
                length = int(re.search(rb"/Length (\d+)", dict_part).group(1))
                assert rest[length:].startswith(b"\nendstream\nendobj")
                stream = rest[:length]
                if b"/FlateDecode" in dict_part:
                    stream = zlib.decompress(stream)
                self.objects[num] = dict_part + b"stream\n" + stream
            else:
                self.objects[num] = body.split(b"\nendobj", 1)[0]

    def ref(self, key: bytes, body: bytes) -> int:
        return int(re.search(rb"/" + key + rb" (\d+) 0 R", body).group(1))

    def pages(self) -> list[tuple[list[float], bytes]]:
        catalog = self.objects[self.ref(b"Root", self.trailer)]
        assert b"/Type /Catalog" in catalog
        tree = self.objects[self.ref(b"Pages", catalog)]
        assert b"/Type /Pages" in tree
        kids = [int(k) for k in re.findall(rb"(\d+) 0 R", re.search(rb"/Kids \[(.*?)\]", tree).group(1))]
        assert int(re.search(rb"/Count (\d+)", tree).group(1)) == len(kids)
        out = []
        for k in kids:
            page = self.objects[k]
            assert b"/Type /Page " in page and b"/Parent 2 0 R" in page
            font = self.objects[int(re.search(rb"/F1 (\d+) 0 R", page).group(1))]
            assert b"/BaseFont /Helvetica" in font and b"/Subtype /Type1" in font
            box = [float(v) for v in re.search(rb"/MediaBox \[(.*?)\]", page).group(1).split()]
            content = self.objects[self.ref(b"Contents", page)].split(b"stream\n", 1)[1]
            out.append((box, content))
        return out


_NUM = rb"(-?\d+(?:\.\d+)?)"


def _pdf_rects(content: bytes) -> list[Box]:
    pattern = b" ".join([_NUM] * 4) + b" re"
    return [tuple(map(float, m)) for m in re.findall(pattern, content)]


def _pdf_texts(content: bytes) -> list[str]:
    return [t.decode("cp1252") for t in re.findall(rb"\((.*?)\) Tj", content)]


def _clusters(rects: list[Box]) -> list[list[Box]]:
    """Group rectangles that touch or overlap (union-find)."""
    parent = list(range(len(rects)))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, a in enumerate(rects):
        for j, b in enumerate(rects[:i]):
            touch_x = a[0] <= b[0] + b[2] + 1e-6 and b[0] <= a[0] + a[2] + 1e-6
            touch_y = a[1] <= b[1] + b[3] + 1e-6 and b[1] <= a[1] + a[3] + 1e-6
            if touch_x and touch_y:
                parent[find(i)] = find(j)
    groups: dict[int, list] = {}
    for i, r in enumerate(rects):
        groups.setdefault(find(i), []).append(r)
    return list(groups.values())


@pytest.mark.parametrize(("paper", "size_pt"), [("a4", (595.275591, 841.889764)), ("letter", (612.0, 792.0))])
def test_pdf_sheet_structure_size_and_ids(tmp_path: Path, paper: str, size_pt: tuple[float, float]) -> None:
    name, mm, ids = "DICT_5X5_100", 40.0, list(range(30))
    path = tags.write_pdf_sheet(tmp_path / "sheet.pdf", name, ids, mm, paper=paper)
    pages = _Pdf(path.read_bytes()).pages()
    assert len(pages) >= 2  # 30 markers of 40 mm do not fit on one page
    side_pt, cell_pt = mm * PT, mm * PT / 7
    s = PX_PER_MM / PT  # px per pt
    found: list[int] = []
    for box, content in pages:
        assert box[:2] == [0, 0]
        assert abs(box[2] - size_pt[0]) < 1e-5 and abs(box[3] - size_pt[1]) < 1e-5
        rects = _pdf_rects(content)
        flipped = [(x, box[3] - y - h, w, h, 0) for x, y, w, h in rects]  # PDF y is up
        img = _rasterize(flipped, box[2], box[3], s)
        corners = _detect_corners(img, name)
        assert corners
        found += corners
        texts = _pdf_texts(content)
        in_marker = set()
        for marker_id, c in corners.items():
            x = c[:, 0] / s
            y = box[3] - c[:, 1] / s
            own = [
                r for r in rects
                if x.min() - cell_pt / 2 < r[0] + r[2] / 2 < x.max() + cell_pt / 2
                and y.min() - cell_pt / 2 < r[1] + r[3] / 2 < y.max() + cell_pt / 2
            ]  # fmt: skip
            in_marker.update(own)
            x0, y0, x1, y1 = _bbox(own)
            assert abs((x1 - x0) - side_pt) < 1e-6 and abs((y1 - y0) - side_pt) < 1e-6
            margin = 10 * PT
            assert x0 >= margin and y0 >= margin and x1 <= box[2] - margin and y1 <= box[3] - margin
            assert f"{name}  id {marker_id}  40 mm" in texts
        bars = _clusters([r for r in rects if r not in in_marker])
        assert len(bars) == len(corners)
        for bar in bars:
            x0, _, x1, _ = _bbox(bar)
            assert abs((x1 - x0) - 50 * PT) < 1e-6
        assert texts.count("50 mm \u2014 measure this to check the printer did not rescale") == len(bars)
    assert sorted(found) == ids


def test_pdf_rects_are_merged_per_row(tmp_path: Path) -> None:
    path = tags.write_pdf_sheet(tmp_path / "one.pdf", "DICT_4X4_50", [0], 50.0)
    ((_, content),) = _Pdf(path.read_bytes()).pages()
    marker_rects = [r for r in _pdf_rects(content) if r[3] > 1.0 * PT]  # cells are 8.3 mm tall, bar 0.6 mm
    bits = tags.marker_bits("DICT_4X4_50", 0)
    runs = sum(len(re.findall("0+", "".join(map(str, row)))) for row in bits)
    ticks = 6
    assert len(marker_rects) == runs + ticks


# --------------------------------------------------------------------------- generate() and the CLI


def test_generate_writes_everything_atomically(tmp_path: Path) -> None:
    out = tmp_path / "new" / "tags"
    paths = tags.generate("DICT_APRILTAG_16h5", [0, 7, 29], 200, 40.0, out, paper="letter")
    names = sorted(p.name for p in paths)
    assert names == sorted(
        ["DICT_APRILTAG_16h5_id0.png", "DICT_APRILTAG_16h5_id7.png", "DICT_APRILTAG_16h5_id29.png",
         "DICT_APRILTAG_16h5_40mm.svg", "DICT_APRILTAG_16h5_40mm.pdf"]
    )  # fmt: skip
    assert sorted(p.name for p in out.iterdir()) == names  # no temp files left behind
    assert all(p.stat().st_size > 0 for p in paths)
    assert _detect(cv2.imread(str(out / "DICT_APRILTAG_16h5_id29.png"), 0), "DICT_APRILTAG_16h5") == [29]


def test_failed_write_leaves_no_temp_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "m.png"
    target.write_bytes(b"old")

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(InputError, match="cannot write .*m.png: disk full"):  # a message, not a traceback
        tags.write_png(target, "DICT_4X4_50", 1)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["m.png"]


def test_generate_validates_before_writing(tmp_path: Path) -> None:
    out = tmp_path / "o"
    with pytest.raises(InputError, match="valid formats: png, svg, pdf"):
        tags.generate("DICT_4X4_50", [0], 400, 50, out, formats={"png", "jpeg"})
    with pytest.raises(InputError, match="does not fit"):
        tags.generate("DICT_4X4_50", [0], 400, 500, out)
    with pytest.raises(InputError, match="too small"):
        tags.generate("DICT_4X4_50", [0], 3, 50, out)
    assert not out.exists()


@pytest.fixture
def run_cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):
    def run(*argv: str) -> tuple[int, str, str]:
        rc = cli.main(["generate", *argv])
        out, err = capsys.readouterr()
        return rc, out, err

    return run


def test_cli_success(run_cli, tmp_path: Path) -> None:
    rc, out, err = run_cli(
        "--dict", "DICT_6X6_250", "--ids", "0-2,7", "--out", str(tmp_path), "--format", "png,pdf"
    )
    assert rc == 0, err
    printed = [Path(line) for line in out.splitlines()]
    assert [p.name for p in printed] == [
        "DICT_6X6_250_id0.png", "DICT_6X6_250_id1.png", "DICT_6X6_250_id2.png", "DICT_6X6_250_id7.png",
        "DICT_6X6_250_50mm.pdf",
    ]  # fmt: skip
    assert all(p.is_file() for p in printed)
    assert sorted(tmp_path.iterdir()) == sorted(printed)
    rc, out, _ = run_cli("--dict", "6x6_250", "--id", "3", "--out", str(tmp_path / "b"), "--format", "svg")
    assert rc == 0 and out.strip().endswith("DICT_6X6_250_50mm.svg")


def test_cli_list(run_cli) -> None:
    rc, out, _ = run_cli("--list")
    lines = out.splitlines()
    assert rc == 0 and len(lines) == 1 + len(all_dictionaries())
    assert re.search(r"DICT_6X6_250\s+6\s+250\s+0\.\.249", out)
    assert re.search(r"DICT_APRILTAG_36h11\s+6\s+587\s+0\.\.586", out)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--dict", "DICT_9X9_1", "--id", "0"], "DICT_4X4_50"),
        (["--dict", "DICT_6X6_250", "--id", "250"], "0..249"),
        (["--dict", "DICT_6X6_250", "--id", "x"], "whole number"),
        (["--dict", "DICT_6X6_250", "--ids", "3-x"], "0-9,12"),
        (["--dict", "DICT_6X6_250", "--ids", "9-3"], "below"),
        (["--dict", "DICT_6X6_250", "--ids", "0-250"], "0..249"),
        (["--dict", "DICT_6X6_250", "--id", "1", "--format", "png,gif"], "png, svg, pdf"),
        (["--dict", "DICT_6X6_250", "--id", "1", "--size-px", "0"], "--size-px must be positive"),
        (["--dict", "DICT_6X6_250", "--id", "1", "--marker-mm", "-5"], "--marker-mm must be positive"),
        (["--dict", "DICT_6X6_250", "--id", "1", "--marker-mm", "400"], "does not fit"),
        (["--dict", "DICT_6X6_250", "--id", "1", "--paper", "a3"], "a4, letter"),
        (["--dict", "DICT_6X6_250"], "--id N or --ids"),
        (["--id", "1"], "--dict NAME is required"),
    ],
)
def test_cli_errors_are_one_line(run_cli, tmp_path: Path, argv: list[str], expected: str) -> None:
    out_dir = tmp_path / "out"
    rc, out, err = run_cli(*argv, "--out", str(out_dir))
    assert rc != 0
    assert err.startswith("posedetector: error:") and err.count("\n") == 1
    assert expected in err
    assert "Traceback" not in err and out == ""
    assert not out_dir.exists()


def test_cli_out_that_is_a_file_is_one_line(run_cli, tmp_path: Path) -> None:
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    rc, _, err = run_cli("--dict", "DICT_4X4_50", "--id", "1", "--out", str(blocker / "sub"))
    assert rc != 0 and err.count("\n") == 1 and "cannot create --out" in err and "Traceback" not in err
