"""Rigid objects carrying several markers: GridBoards, ChArUco boards and user-defined marker sets.

All the visible markers' corners go into one ``solvePnP``, so the object's pose is better
determined than any single marker's (more points, spread wider). Definitions are JSON files:

```json
{"name": "gripper", "type": "markers", "dictionary": "DICT_6X6_250",
 "markers": [{"id": 3, "side_mm": 30, "rvec": [0, 0, 0], "tvec_mm": [0, 0, 0]},
             {"id": 4, "side_mm": 30, "rvec": [0, 0, 0], "tvec_mm": [80, 0, 0]}]}
{"name": "board", "type": "grid", "dictionary": "DICT_6X6_250", "size": [5, 7],
 "marker_mm": 40, "separation_mm": 10, "first_id": 0}
{"name": "charuco", "type": "charuco", "dictionary": "DICT_6X6_250", "size": [5, 7],
 "square_mm": 40, "marker_mm": 20, "legacy": false}
```

For ``markers``, each entry's ``rvec``/``tvec_mm`` is ``marker2object``; the object frame is yours.
For boards, the frame is OpenCV's (origin at the board's top-left corner, x right, y down).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from posedetector.errors import InputError
from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import euler_zyx_deg, rvec_to_matrix
from posedetector.io.files import read_input_file
from posedetector.io.settings import MARKER_MM_RANGE
from posedetector.markers import dictionaries
from posedetector.markers.boards import marker_object_points
from posedetector.markers.detector import Detection


@dataclass(frozen=True)
class RigidObject:
    name: str
    dictionary: str
    corners_mm: dict[int, np.ndarray]
    """Each marker id's four corners (4, 3) in the object frame, in OpenCV's corner order."""

    @classmethod
    def from_markers(cls, name: str, dictionary: str, markers: list[dict]) -> RigidObject:
        corners = {}
        for m in markers:
            marker_id = dictionaries.check_id(dictionary, int(m["id"]))
            rvec = _finite(m.get("rvec", [0, 0, 0]), f"id {marker_id}: rvec")
            t = _finite(m.get("tvec_mm", [0, 0, 0]), f"id {marker_id}: tvec_mm")
            side = _length(m["side_mm"], f"id {marker_id}: side_mm")
            corners[marker_id] = marker_object_points(side) @ rvec_to_matrix(rvec).T + t
        return cls(name, dictionary, corners)

    @classmethod
    def from_board(cls, name: str, dictionary: str, board: cv2.aruco.Board) -> RigidObject:
        ids = board.getIds().ravel()
        pts = board.getObjPoints()
        return cls(
            name,
            dictionary,
            {int(i): np.asarray(p, np.float64).reshape(4, 3) for i, p in zip(ids, pts, strict=True)},
        )

    @property
    def marker_ids(self) -> list[int]:
        return sorted(self.corners_mm)


@dataclass(frozen=True)
class ObjectPose:
    name: str
    marker_ids: list[int]
    rvec: np.ndarray
    """object2cam rotation (Rodrigues, rad)."""
    tvec_mm: np.ndarray
    """object2cam translation: the object origin in the camera frame, mm."""
    reprojection_error_px: float

    @property
    def cam2object_mm(self) -> np.ndarray:
        return -rvec_to_matrix(self.rvec).T @ self.tvec_mm

    def to_json(self) -> dict:
        roll, pitch, yaw = euler_zyx_deg(rvec_to_matrix(self.rvec).T)
        return {
            "name": self.name,
            "marker_ids": self.marker_ids,
            "rvec": [round(float(x), 6) for x in self.rvec],
            "tvec_mm": [round(float(x), 3) for x in self.tvec_mm],
            "cam2object_mm": [round(float(x), 3) for x in self.cam2object_mm],
            "euler_deg": {"roll": round(roll, 3), "pitch": round(pitch, 3), "yaw": round(yaw, 3)},
            "reprojection_error_px": round(self.reprojection_error_px, 4),
        }


def solve_object(obj: RigidObject, detections: list[Detection], camera: CameraModel) -> ObjectPose | None:
    """The object's pose from every visible marker of it, or None when none is visible."""
    seen = [d for d in detections if d.marker_id in obj.corners_mm]
    if not seen:
        return None
    obj_pts = np.concatenate([obj.corners_mm[d.marker_id] for d in seen])
    img_pts = np.concatenate([d.corners_px for d in seen])
    k, dist = camera.camera_matrix, camera.dist_coeffs
    # Start from the best single-marker IPPE solution (no local minimum), then refine on all corners.
    best = None
    for d in seen:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            obj.corners_mm[d.marker_id], d.corners_px, k, dist, flags=cv2.SOLVEPNP_IPPE
        )
        for rv, tv in zip(rvecs, tvecs, strict=True):
            proj, _ = cv2.projectPoints(obj_pts, rv, tv, k, dist)
            e = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
            if best is None or e < best[2]:
                best = (rv.copy(), tv.copy(), e)
    assert best is not None
    rvec, tvec = cv2.solvePnPRefineLM(obj_pts, img_pts, k, dist, best[0], best[1])
    proj, _ = cv2.projectPoints(obj_pts, rvec, tvec, k, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
    return ObjectPose(obj.name, sorted(d.marker_id for d in seen), rvec.ravel(), tvec.ravel(), err)


def _finite(value: object, what: str) -> np.ndarray:
    """Three finite numbers, or ValueError naming ``what``."""
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ValueError(f"{what} must be three finite numbers, got {value!r}")
    return v


def _length(value: object, what: str, low: float = MARKER_MM_RANGE[0]) -> float:
    """A length in mm in ``low``..the largest marker side, or ValueError naming ``what``."""
    mm = float(value)  # type: ignore[arg-type]
    if not low <= mm <= MARKER_MM_RANGE[1]:  # also false for NaN
        raise ValueError(f"{what} must be in {low:g}..{MARKER_MM_RANGE[1]:g} mm, got {mm:g}")
    return mm


def _board_size(value: object) -> tuple[int, int]:
    """A board's (columns, rows), each 1..100, or ValueError."""
    cols, rows = (int(x) for x in value)  # type: ignore[attr-defined]
    if not (1 <= cols <= 100 and 1 <= rows <= 100):
        raise ValueError(f"size must be two whole numbers of 1..100, got {value!r}")
    return cols, rows


def load_object(path: str | Path) -> RigidObject:
    """Read an object definition (see the module docstring); errors name the file and the problem."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"object file {p} not found")
    raw = read_input_file(p, "--object")  # a device or a FIFO is refused unread
    try:
        spec = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"object file {p}: not valid JSON ({e})") from None
    if not isinstance(spec, dict):
        raise InputError(f"object file {p}: expected a JSON object {{...}}, got {type(spec).__name__}")
    try:
        kind = spec.get("type", "markers")
        dictionary = dictionaries.info(spec["dictionary"]).name
        name = str(spec.get("name", p.stem))
        d = dictionaries.get_dictionary(dictionary)
        if kind == "markers":
            if not spec["markers"]:
                raise ValueError("no markers listed")
            return RigidObject.from_markers(name, dictionary, spec["markers"])
        if kind == "grid":
            cols, rows = _board_size(spec["size"])
            ids = np.arange(cols * rows) + int(spec.get("first_id", 0))
            for i in ids:
                dictionaries.check_id(dictionary, int(i))
            marker_mm = _length(spec["marker_mm"], "marker_mm")
            separation_mm = _length(spec["separation_mm"], "separation_mm", low=0.0)
            board = cv2.aruco.GridBoard((cols, rows), marker_mm, separation_mm, d, ids)
            return RigidObject.from_board(name, dictionary, board)
        if kind == "charuco":
            cols, rows = _board_size(spec["size"])
            square_mm, marker_mm = (
                _length(spec["square_mm"], "square_mm"),
                _length(spec["marker_mm"], "marker_mm"),
            )
            if not marker_mm < square_mm:
                raise ValueError(f"marker_mm {marker_mm:g} must be smaller than square_mm {square_mm:g}")
            board = cv2.aruco.CharucoBoard((cols, rows), square_mm, marker_mm, d)
            board.setLegacyPattern(bool(spec.get("legacy", False)))
            return RigidObject.from_board(name, dictionary, board)
        raise ValueError(f"unknown type {kind!r} (markers, grid or charuco)")
    except InputError as e:
        raise InputError(f"object file {p}: {e}") from None
    except (KeyError, TypeError, ValueError, cv2.error) as e:
        what = f"missing key {e}" if isinstance(e, KeyError) else str(e).strip().splitlines()[-1]
        raise InputError(f"object file {p}: {what}") from None
