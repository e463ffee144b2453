"""The synthetic camera mounted on a pan-tilt unit, for closing the follow loop without hardware.

The world is the pan-tilt's ``base`` frame (OpenCV axes at home: x right, y down, z forward).
A marker moves on a path given as base-frame bearings (azimuth right +, elevation up +, range);
the camera rides the mount, ``cam2base = T(pan about y) · T(tilt axis offset) · Rx(tilt) ·
T(camera offset)``, so its view depends on the angles the servos actually reached.

Each frame is rendered from the angles *read back from the driver* (Maestro: get position; line
protocol: ``?``), passed through the servo horn's mechanics (first-order lag and top speed: the
read-back is the pulse, not the shaft). The loop therefore closes the same way with a simulated
board, a board on a pty, or real hardware on the desk.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from posedetector.geometry.camera_model import CameraModel
from posedetector.geometry.transforms import matrix_to_rvec, rot_x, rot_y
from posedetector.pantilt.dynamics import ServoHorn
from posedetector.pantilt.sim.device import SimClock
from posedetector.sim.effects import Effects, apply_camera, lighting_field, to_uint8
from posedetector.sim.renderer import Placement, Renderer
from posedetector.sim.scene import FACING_CAMERA
from posedetector.sim.targets import MarkerTarget
from posedetector.sources.base import Frame, RenderedSource, SceneHints, SourceInfo


def follow_camera(width: int = 640, height: int = 480) -> CameraModel:
    """A small webcam-like camera, ~60° horizontal field of view, mild barrel distortion."""
    f = 554.0 * width / 640.0
    return CameraModel.from_focal(width, height, f, dist=(-0.08, 0.03, 0.0, 0.0, 0.0), name="synthetic-ptu")


@dataclass(frozen=True)
class MountGeometry:
    """Offsets of a real mount (mm): tilt axis in the pan frame, camera centre in the tilt frame."""

    tilt_axis_mm: tuple[float, float, float] = (0.0, -20.0, 0.0)
    camera_mm: tuple[float, float, float] = (0.0, 0.0, 15.0)

    def cam2base(self, pan_deg: float, tilt_deg: float) -> np.ndarray:
        """(4, 4) transform of camera coordinates to base coordinates (mm)."""
        pan2base = np.eye(4)
        pan2base[:3, :3] = rot_y(pan_deg)
        tilt2pan = np.eye(4)
        tilt2pan[:3, :3] = rot_x(tilt_deg)
        tilt2pan[:3, 3] = self.tilt_axis_mm
        cam2tilt = np.eye(4)
        cam2tilt[:3, 3] = self.camera_mm
        return pan2base @ tilt2pan @ cam2tilt


@dataclass(frozen=True)
class Waypoint:
    """The marker at ``t_s``: bearing (deg) from the base origin; not ``visible``: hidden until the next."""

    t_s: float
    az_deg: float
    el_deg: float
    visible: bool = True


@dataclass(frozen=True)
class BearingPath:
    """Piecewise-linear motion between waypoints in bearing (deg), repeating every ``period_s`` (0: never)."""

    waypoints: tuple[Waypoint, ...]
    range_mm: float = 500.0
    period_s: float = 0.0
    wobble_deg: tuple[float, float] = (15.0, 10.0)
    """Amplitude of the marker's slow turning about its own y and x axes, so it never faces squarely."""

    def at(self, t: float) -> tuple[float, float, bool]:
        """(azimuth deg, elevation deg, visible) at ``t`` s."""
        if self.period_s > 0:
            t = t % self.period_s
        w = self.waypoints
        if t <= w[0].t_s:
            return w[0].az_deg, w[0].el_deg, w[0].visible
        for a, b in zip(w, w[1:], strict=False):
            if a.t_s <= t < b.t_s:
                s = (t - a.t_s) / (b.t_s - a.t_s)
                return a.az_deg + s * (b.az_deg - a.az_deg), a.el_deg + s * (b.el_deg - a.el_deg), a.visible
        return w[-1].az_deg, w[-1].el_deg, w[-1].visible

    def marker2base(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(rotation, translation mm) of the marker in the base frame, or None while it is hidden."""
        az, el, visible = self.at(t)
        if not visible:
            return None
        a, e = math.radians(az), math.radians(el)
        pos = self.range_mm * np.array([math.sin(a) * math.cos(e), -math.sin(e), math.cos(a) * math.cos(e)])
        wy, wx = self.wobble_deg
        wobble = rot_y(wy * math.sin(0.31 * t)) @ rot_x(wx * math.sin(0.23 * t + 1.0))
        # Facing the mount: the marker's z points back along the line of sight.
        r = rot_y(az) @ rot_x(el) @ FACING_CAMERA @ wobble
        return r, pos


def default_path() -> BearingPath:
    """Starts 15° off axis and still, then moves at 10°/s, pauses, vanishes for 3 s, returns; 20 s loop."""
    w = (
        Waypoint(0.0, 12.0, -9.0),
        Waypoint(3.0, 12.0, -9.0),
        Waypoint(6.0, -18.0, -9.0),
        Waypoint(7.5, -18.0, -9.0),
        Waypoint(9.0, -18.0, 6.0),
        Waypoint(10.0, -18.0, 6.0),
        Waypoint(12.8, 10.0, 10.0),
        Waypoint(13.0, 10.0, 10.0, visible=False),
        Waypoint(16.0, 5.0, -4.0),
        Waypoint(18.0, 5.0, -4.0),
        Waypoint(19.5, 12.0, -9.0),
        Waypoint(20.0, 12.0, -9.0),
    )
    return BearingPath(w, range_mm=500.0, period_s=20.0)


@dataclass
class MountMechanics:
    """The servo shafts behind the read-back pulses: first-order lag and top speed, per axis (deg)."""

    lag_s: float = 0.075
    max_rate_dps: float = 400.0
    pan: ServoHorn = field(init=False)
    tilt: ServoHorn = field(init=False)
    _t: float | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.pan = ServoHorn(self.lag_s, self.max_rate_dps)
        self.tilt = ServoHorn(self.lag_s, self.max_rate_dps)

    def reset(self, pan_deg: float, tilt_deg: float, t_s: float) -> None:
        self.pan.pos, self.tilt.pos, self._t = pan_deg, tilt_deg, t_s

    def update(self, t_s: float, pulse_deg: tuple[float | None, float | None]) -> tuple[float, float]:
        """Shaft angles (deg) at ``t_s`` given the pulses read back now (None: pulses off, shaft stays)."""
        if self._t is None:
            self.reset(pulse_deg[0] or 0.0, pulse_deg[1] or 0.0, t_s)
        dt = t_s - (self._t or t_s)
        self._t = t_s
        for horn, p in ((self.pan, pulse_deg[0]), (self.tilt, pulse_deg[1])):
            if p is not None and dt > 0:
                horn.advance(p, dt)
        return self.pan.pos, self.tilt.pos


@dataclass(frozen=True)
class MountTruth:
    """Ground truth of one frame: marker2cam per visible id, and where the shafts really pointed (deg)."""

    markers: dict[int, tuple[np.ndarray, np.ndarray]]
    shaft_deg: tuple[float, float]
    pulse_deg: tuple[float | None, float | None]


class PanTiltScene:
    """One marker seen by a camera on a pan-tilt mount; renders views for given shaft angles."""

    def __init__(
        self,
        camera: CameraModel | None = None,
        path: BearingPath | None = None,
        *,
        dictionary: str = "DICT_6X6_250",
        marker_id: int = 7,
        side_mm: float = 50.0,
        mount: MountGeometry | None = None,
        effects: Effects | None = None,
        supersample: int = 2,
        fps: float = 30.0,
        seed: int = 0,
    ) -> None:
        self.camera = camera or follow_camera()
        self.path = path or default_path()
        self.dictionary = dictionary
        self.marker_id = marker_id
        self.side_mm = side_mm
        self.mount = mount or MountGeometry()
        self.effects = effects or Effects(clutter=False)
        self.fps = fps
        self.seed = seed
        self._target = MarkerTarget(dictionary, marker_id, side_mm)
        self._renderer = Renderer(self.camera, supersample)
        rng = np.random.default_rng(seed)
        w, h = self.camera.image_size
        self._gain = lighting_field(w, h, self.effects.lighting, rng)

    def marker2cam(self, t: float, pan_deg: float, tilt_deg: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(rvec rad, tvec mm) of the marker in the camera frame at these shaft angles; None if hidden."""
        m = self.path.marker2base(t)
        if m is None:
            return None
        r_m2b, t_m2b = m
        base2cam = np.linalg.inv(self.mount.cam2base(pan_deg, tilt_deg))
        r = base2cam[:3, :3] @ r_m2b
        tv = base2cam[:3, :3] @ t_m2b + base2cam[:3, 3]
        return matrix_to_rvec(r), tv

    def render(self, index: int, markers: dict[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """Gray uint8 frame showing ``markers`` (marker2cam), with the scene's camera effects."""
        placements = [Placement(self._target, rv, tv) for rv, tv in markers.values()]
        radiance = self._renderer.render(placements, 0.55)
        rng = np.random.default_rng((self.seed, index))
        return to_uint8(apply_camera(radiance, self.effects, rng, self._gain))

    @property
    def hints(self) -> SceneHints:
        return SceneHints(self.camera, self.dictionary, self.side_mm, {self.marker_id: self.side_mm})


class PanTiltCameraSource(RenderedSource):
    """The synthetic camera riding the pan-tilt: every frame is rendered from the read-back angles.

    ``read_pulses()`` returns the driver's read-back in deg (None for an axis with pulses off).
    With ``clock`` (a :class:`SimClock` shared with a simulated board) time is simulated: frame k
    is at k/fps and nothing waits; with ``realtime`` frames are paced at the scene's fps and
    stamped with the wall-clock time they were taken at, for real or pty boards.
    ``render=False`` gives empty images (for a processor that reads the frames' ``truth``).
    """

    reads_pantilt = True

    def __init__(
        self,
        scene: PanTiltScene,
        read_pulses: Callable[[], tuple[float | None, float | None]],
        *,
        clock: SimClock | None = None,
        mechanics: MountMechanics | None = None,
        realtime: bool = False,
        render: bool = True,
    ) -> None:
        self.scene = scene
        self.read_pulses = read_pulses
        self.clock = clock
        self.mechanics = mechanics or MountMechanics()
        self.realtime = realtime
        self.render = render
        self.hints = scene.hints
        w, h = scene.camera.image_size
        self._info = SourceInfo(f"synthetic camera on the pan-tilt ({w}x{h})", w, h, scene.fps)
        self._open = False
        self.monotonic_origin_s: float | None = None
        """With ``realtime``: ``time.monotonic()`` at t = 0, so frame times map onto the wall clock."""

    @property
    def simulated_time(self) -> bool:
        return self.clock is not None

    def frames(self) -> Iterator[Frame]:
        if not self._open:
            self.open()
        start = time.monotonic()
        if self.realtime:
            self.monotonic_origin_s = start
        index = 0
        while self._open:
            t = index / self.scene.fps
            if self.clock is not None:
                self.clock.set(t)
            if self.realtime:
                delay = start + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                # A late frame is exposed late: the servos and the marker have moved on in real time.
                t = max(t, time.monotonic() - start)
            pulses = self.read_pulses()
            shaft = self.mechanics.update(t, pulses)
            seen = self.scene.marker2cam(t, *shaft)
            markers = {} if seen is None else {self.scene.marker_id: seen}
            image = self.scene.render(index, markers) if self.render else np.zeros((0, 0), np.uint8)
            yield Frame(image, index, t, truth=MountTruth(markers, shaft, pulses))
            index += 1
