"""Real frame sources (files, folders, cameras, Pi camera) and camera discovery."""

from __future__ import annotations

import json
import struct
import sys
import types
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from posedetector import cli
from posedetector.errors import SourceError
from posedetector.io.settings import CameraSettings
from posedetector.sources import camera as camera_mod
from posedetector.sources import discovery, make_source
from posedetector.sources.camera import CameraSource
from posedetector.sources.images import IMAGE_EXTENSIONS, ImageFolderSource, natural_key
from posedetector.sources.picamera import NOT_INSTALLED, PiCameraSource
from posedetector.sources.video import VideoFileSource

# --- image folder -------------------------------------------------------------------------------


def _png(path: Path, value: int, size: tuple[int, int] = (64, 48)) -> None:
    w, h = size
    img = np.full((h, w, 3), value, np.uint8)
    img[0, 0] = (1, 2, 3)
    assert cv2.imwrite(str(path), img)


def test_image_folder_order_names_timestamps_pixels(tmp_path: Path) -> None:
    for name, value in [("img_10.png", 100), ("img_2.PNG", 20), ("img_1.png", 10)]:
        _png(tmp_path / name, value)
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "sub.png").mkdir()  # a folder with an image-like name is not an image

    with ImageFolderSource(tmp_path, CameraSettings(source=str(tmp_path), fps=10)) as src:
        assert (src.info.width, src.info.height, src.info.fps) == (64, 48, 10.0)
        frames = list(src)

    assert [f.name for f in frames] == ["img_1.png", "img_2.PNG", "img_10.png"]
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.timestamp_s for f in frames] == pytest.approx([0.0, 0.1, 0.2])
    assert [int(f.image[10, 10, 0]) for f in frames] == [10, 20, 100]
    assert frames[0].image.shape == (48, 64, 3) and frames[0].image.dtype == np.uint8
    assert tuple(frames[0].image[0, 0]) == (1, 2, 3)  # BGR order kept


def test_image_folder_default_fps_and_make_source(tmp_path: Path) -> None:
    _png(tmp_path / "a.png", 5)
    _png(tmp_path / "b.jpg", 5)
    src = make_source(CameraSettings(source=str(tmp_path)))
    assert isinstance(src, ImageFolderSource)
    with src:
        frames = list(src)
    assert [f.timestamp_s for f in frames] == pytest.approx([0.0, 1 / 30])


def test_natural_key() -> None:
    names = ["img_10.png", "IMG_2.png", "img_1.png", "a.png"]
    assert sorted(names, key=natural_key) == ["a.png", "img_1.png", "IMG_2.png", "img_10.png"]


def test_image_folder_empty(tmp_path: Path) -> None:
    (tmp_path / "readme.md").write_text("x")
    with pytest.raises(SourceError) as e:
        ImageFolderSource(tmp_path).open()
    msg = str(e.value)
    assert "no images" in msg and str(tmp_path) in msg
    assert all(ext in msg for ext in IMAGE_EXTENSIONS)


def test_image_folder_corrupt_image(tmp_path: Path) -> None:
    _png(tmp_path / "a_1.png", 10)
    (tmp_path / "a_2.png").write_bytes(b"\x89PNG not really a png" * 10)
    with ImageFolderSource(tmp_path) as src, pytest.raises(SourceError, match=r"a_2\.png"):
        list(src)
    # A corrupt first image fails at open.
    (tmp_path / "a_0.png").write_bytes(b"garbage")
    with pytest.raises(SourceError, match=r"a_0\.png"):
        ImageFolderSource(tmp_path).open()


def test_image_folder_mismatched_sizes(tmp_path: Path) -> None:
    _png(tmp_path / "f1.png", 10, (64, 48))
    _png(tmp_path / "f2.png", 10, (32, 48))
    with ImageFolderSource(tmp_path) as src, pytest.raises(SourceError) as e:
        list(src)
    msg = str(e.value)
    assert "f2.png" in msg and "32x48" in msg and "64x48" in msg


# --- video file ---------------------------------------------------------------------------------

N_FRAMES, FPS = 20, 25.0


@pytest.fixture(scope="module")
def video_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("video") / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (320, 240))
    assert writer.isOpened()
    for i in range(N_FRAMES):
        writer.write(np.full((240, 320, 3), i * 12, np.uint8))  # frame number encoded as intensity
    writer.release()
    return path


def test_video_reads_all_frames_in_order(video_path: Path) -> None:
    with VideoFileSource(video_path, CameraSettings(source=str(video_path))) as src:
        info = src.info
        frames = list(src)
    assert (info.width, info.height, info.fps, info.fourcc) == (320, 240, FPS, "MJPG")
    assert len(frames) == N_FRAMES
    assert [f.index for f in frames] == list(range(N_FRAMES))
    # JPEG shifts flat levels slightly; the frames are 12 levels apart.
    assert [round(float(f.image.mean()) / 12) for f in frames] == list(range(N_FRAMES))
    assert [f.timestamp_s for f in frames] == pytest.approx([i / FPS for i in range(N_FRAMES)])


def test_video_realtime_paces(video_path: Path) -> None:
    import time

    with VideoFileSource(video_path, CameraSettings(source=str(video_path), realtime=True)) as src:
        t0 = time.monotonic()
        frames = list(src)
        elapsed = time.monotonic() - t0
    assert len(frames) == N_FRAMES
    assert elapsed >= (N_FRAMES - 1) / FPS - 0.02


def test_video_truncated_is_corrupt_frame_error(video_path: Path, tmp_path: Path) -> None:
    data = video_path.read_bytes()
    bad = tmp_path / "truncated.avi"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError, match=r"truncated\.avi") as e, VideoFileSource(bad) as src:
        list(src)
    assert "corrupt" in str(e.value) or "cannot read" in str(e.value)


def test_video_garbage_and_empty(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(SourceError, match=r"garbage\.mp4"):
        VideoFileSource(garbage).open()
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(SourceError, match=r"empty\.avi"):
        VideoFileSource(empty).open()


def test_make_source_picks_classes(video_path: Path) -> None:
    assert isinstance(make_source(CameraSettings(source=str(video_path))), VideoFileSource)
    assert isinstance(make_source(CameraSettings(source="/dev/video0")), CameraSource)
    assert isinstance(make_source(CameraSettings(source="3")), CameraSource)
    assert isinstance(make_source(CameraSettings(source="picamera2:1")), PiCameraSource)


# --- V4L2 camera --------------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["/dev/video99", "99"])
def test_camera_missing_device(spec: str) -> None:
    src = CameraSource(CameraSettings(source=spec))
    with pytest.raises(SourceError) as e:
        src.open()
    msg = str(e.value)
    assert "/dev/video99" in msg and "not found" in msg and "posedetector cameras" in msg
    src.close()
    src.close()  # idempotent


class FakeCapture:
    """Stands in for cv2.VideoCapture on a camera that only supports 640x480 YUYV @ 30 and then dies."""

    def __init__(self, frames: int) -> None:
        self.frames_left = frames
        self.props: dict[int, float] = {
            cv2.CAP_PROP_FRAME_WIDTH: 640,
            cv2.CAP_PROP_FRAME_HEIGHT: 480,
            cv2.CAP_PROP_FPS: 30.0,
            cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter.fourcc(*"YUYV")),
        }
        self.sets: list[tuple[int, float]] = []
        self.released = 0

    def isOpened(self) -> bool:  # noqa: N802
        return True

    def set(self, prop: int, value: float) -> bool:
        self.sets.append((prop, value))
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def read(self) -> tuple[bool, Any]:
        if self.frames_left <= 0:
            return False, None
        self.frames_left -= 1
        return True, np.zeros((480, 640, 3), np.uint8)

    def release(self) -> None:
        self.released += 1


def test_camera_reads_back_mode_warns_and_detects_unplug(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeCapture(frames=4)
    monkeypatch.setattr(camera_mod, "_preflight", lambda device: None)
    monkeypatch.setattr(camera_mod, "_open_capture", lambda target, api: fake)
    monkeypatch.setattr(CameraSource, "RETRY_DELAY_S", 0.0)
    settings = CameraSettings(source="/dev/video7", width=1920, height=1080, fps=60, fourcc="MJPG")
    src = CameraSource(settings)
    with pytest.warns(UserWarning, match="1920x1080 -> 640x480") as w:
        info = src.open()
    assert "fps 60 -> 30" in str(w[0].message) and "MJPG -> YUYV" in str(w[0].message)
    assert (info.width, info.height, info.fps, info.fourcc) == (640, 480, 30.0, "YUYV")
    # FOURCC is applied before the size, then the frame rate.
    assert [p for p, _ in fake.sets] == [
        cv2.CAP_PROP_FOURCC,
        cv2.CAP_PROP_FRAME_WIDTH,
        cv2.CAP_PROP_FRAME_HEIGHT,
        cv2.CAP_PROP_FPS,
    ]
    got = []
    with pytest.raises(SourceError, match=r"camera /dev/video7 stopped delivering frames \(unplugged\?\)"):
        for frame in src:
            got.append(frame)
    assert [f.index for f in got] == [0, 1, 2, 3]  # the frame read at open is delivered, not dropped
    ts = [f.timestamp_s for f in got]
    assert ts == sorted(ts) and ts[0] >= 0.0 and ts[-1] < 5.0
    src.close()
    src.close()
    assert fake.released == 1


def test_camera_no_warning_when_mode_matches(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(camera_mod, "_preflight", lambda device: None)
    monkeypatch.setattr(camera_mod, "_open_capture", lambda target, api: FakeCapture(frames=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with CameraSource(CameraSettings(source="0", width=640, height=480, fps=30, fourcc="YUYV")) as src:
            assert src.info.width == 640


def test_camera_opens_but_no_frames_is_busy_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeCapture(frames=0)
    monkeypatch.setattr(camera_mod, "_preflight", lambda device: None)
    monkeypatch.setattr(camera_mod, "_open_capture", lambda target, api: fake)
    with pytest.raises(SourceError, match="another program"):
        CameraSource(CameraSettings(source="/dev/video7", fourcc=None)).open()
    assert fake.released == 1


# --- Raspberry Pi camera ------------------------------------------------------------------------


def test_picamera2_not_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "picamera2", None)  # makes `import picamera2` raise ImportError
    src = PiCameraSource(CameraSettings(source="picamera2"))
    with pytest.raises(SourceError) as e:
        src.open()
    msg = str(e.value)
    assert msg == NOT_INSTALLED
    assert msg.startswith("Picamera2 is not installed")
    assert "sudo apt install python3-picamera2" in msg
    assert "--system-site-packages" in msg and "VENV_FLAGS=--system-site-packages" in msg


class FakeRequest:
    def __init__(self, ts_ns: int) -> None:
        self.ts_ns = ts_ns

    def make_array(self, name: str) -> np.ndarray:
        assert name == "main"
        return np.full((720, 1280, 3), 7, np.uint8)

    def get_metadata(self) -> dict[str, Any]:
        return {"SensorTimestamp": self.ts_ns, "FrameDuration": 33333}

    def release(self) -> None:
        pass


class FakePicamera2:
    opened: list[int] = []
    configs: list[dict[str, Any]] = []

    def __init__(self, num: int) -> None:
        FakePicamera2.opened.append(num)
        self.camera_properties = {"Model": "imx708"}
        self.t = 5_000_000_000
        self.closed = False

    @staticmethod
    def global_camera_info() -> list[dict[str, Any]]:
        return [{"Model": "imx219", "Num": 0, "Id": "a"}, {"Model": "imx708", "Num": 1, "Id": "b"}]

    def create_video_configuration(self, main: dict[str, Any], controls: dict[str, Any]) -> dict[str, Any]:
        return {"main": main, "controls": controls}

    def configure(self, config: dict[str, Any]) -> None:
        FakePicamera2.configs.append(config)

    def start(self) -> None:
        pass

    def capture_request(self) -> FakeRequest:
        self.t += 33_333_000
        return FakeRequest(self.t)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True


def test_picamera2_configuration_and_timestamps(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType("picamera2")
    module.Picamera2 = FakePicamera2  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "picamera2", module)
    with PiCameraSource(CameraSettings(source="picamera2:1", fps=30)) as src:
        frames = [f for _, f in zip(range(3), src, strict=False)]
        info = src.info
    assert FakePicamera2.opened[-1] == 1
    config = FakePicamera2.configs[-1]
    assert config["main"] == {"size": (1280, 720), "format": "RGB888"}
    assert config["controls"] == {"FrameDurationLimits": (33333, 33333)}
    assert (info.width, info.height, info.fps) == (1280, 720, pytest.approx(30.0, abs=0.01))
    assert [f.timestamp_s for f in frames] == pytest.approx([0.0, 0.033333, 0.066666])
    with pytest.raises(SourceError, match="no Pi camera 5: 2 found"):
        PiCameraSource(CameraSettings(source="picamera2:5")).open()


# --- discovery ----------------------------------------------------------------------------------


def _capability(caps: int, device_caps: int, driver: bytes = b"uvcvideo", card: bytes = b"C920") -> bytes:
    return struct.pack(
        "=16s32s32sIII3I", driver, card, b"usb-0000:00:14.0-1", 0x00060800, caps, device_caps, 0, 0, 0
    )


def test_ioctl_numbers_match_kernel_headers() -> None:
    assert discovery.VIDIOC_QUERYCAP == 0x80685600
    assert discovery.VIDIOC_ENUM_FMT == 0xC0405602
    assert discovery.VIDIOC_ENUM_FRAMESIZES == 0xC02C564A
    assert discovery.VIDIOC_ENUM_FRAMEINTERVALS == 0xC034564B


def test_decode_capability_capture_vs_metadata() -> None:
    all_caps = 0x84A00001 | 0x00800000  # what the uvcvideo driver reports for the whole device
    cap = discovery.decode_capability(_capability(all_caps, 0x04200001))
    assert (cap.driver, cap.card, cap.bus_info) == ("uvcvideo", "C920", "usb-0000:00:14.0-1")
    assert cap.is_capture
    meta = discovery.decode_capability(_capability(all_caps, 0x04A00000))
    assert not meta.is_capture
    mplane = discovery.decode_capability(_capability(0x80000000 | 0x1000, 0x1000))
    assert mplane.is_capture and mplane.buf_type == discovery.V4L2_BUF_TYPE_VIDEO_CAPTURE_MPLANE
    # Old drivers without V4L2_CAP_DEVICE_CAPS: `capabilities` describes the node.
    assert discovery.decode_capability(_capability(0x05000001, 0)).is_capture


def test_decode_fmtdesc_frmsize_frmival() -> None:
    mjpg = discovery.str_to_fourcc("MJPG")
    assert mjpg == 0x47504A4D and discovery.fourcc_to_str(mjpg) == "MJPG"
    fmt = struct.pack("=III32sII3I", 1, 1, 1, b"Motion-JPEG", mjpg, 0, 0, 0, 0)
    assert discovery.decode_fmtdesc(fmt) == (1, "MJPG", "Motion-JPEG")
    req = discovery.pack_fmtdesc(3)
    assert len(req) == 64 and struct.unpack_from("=II", req) == (3, 1)

    size = struct.pack("=III6I2I", 0, mjpg, 1, 1280, 720, 0, 0, 0, 0, 0, 0)
    assert discovery.decode_frmsizeenum(size) == (1, [(1280, 720)])
    step = struct.pack("=III6I2I", 0, mjpg, 3, 32, 1920, 2, 32, 1080, 2, 0, 0)
    assert discovery.decode_frmsizeenum(step) == (3, [(32, 32), (1920, 1080)])
    assert len(discovery.pack_frmsizeenum(0, mjpg)) == 44

    ival = struct.pack("=IIIII6I2I", 0, mjpg, 1280, 720, 1, 1, 30, 0, 0, 0, 0, 0, 0)
    assert discovery.decode_frmivalenum(ival) == (1, [30.0])
    ntsc = struct.pack("=IIIII6I2I", 0, mjpg, 1280, 720, 1, 1001, 30000, 0, 0, 0, 0, 0, 0)
    assert discovery.decode_frmivalenum(ntsc) == (1, [29.97])
    req = discovery.pack_frmivalenum(2, mjpg, 1280, 720)
    assert len(req) == 52 and struct.unpack_from("=IIII", req) == (2, mjpg, 1280, 720)


def _fake_sysfs(root: Path) -> Path:
    sysfs = root / "sys" / "class" / "video4linux"
    for node, name, index in [
        ("video0", "HD Pro Webcam C920", 0),
        ("video1", "HD Pro Webcam C920", 1),
        ("video2", "Fake", 0),
        ("video10", "Tenth", 0),
    ]:
        d = sysfs / node
        d.mkdir(parents=True)
        (d / "name").write_text(name + "\n")
        (d / "index").write_text(f"{index}\n")
    (sysfs / "v4l-subdev0").mkdir()  # not a video node
    drv = root / "sys" / "bus" / "usb" / "drivers" / "uvcvideo"
    drv.mkdir(parents=True)
    usbdev = root / "sys" / "devices" / "1-1:1.0"
    usbdev.mkdir(parents=True)
    (usbdev / "driver").symlink_to(drv)
    (sysfs / "video0" / "device").symlink_to(usbdev)
    return sysfs


def test_list_cameras_sysfs_fallback(tmp_path: Path) -> None:
    sysfs = _fake_sysfs(tmp_path)
    dev = tmp_path / "dev"
    dev.mkdir()
    cams = discovery.list_cameras(sysfs_root=sysfs, dev_root=dev)
    real = [c for c in cams if c.device != "synthetic"]
    assert [(c.index, c.device, c.name) for c in real] == [
        (0, str(dev / "video0"), "HD Pro Webcam C920"),
        (2, str(dev / "video2"), "Fake"),
        (10, str(dev / "video10"), "Tenth"),
    ]
    assert real[0].driver == "uvcvideo" and "1-1:1.0" in real[0].bus
    assert all("sysfs" in c.note and c.modes == [] for c in real)  # says the capture check is a guess
    assert cams[-1].device == "synthetic"


def test_list_cameras_without_v4l2(tmp_path: Path) -> None:
    cams = discovery.list_cameras(sysfs_root=tmp_path / "missing", dev_root=tmp_path)
    assert [c.device for c in cams] == ["synthetic"]
    assert cams[0].name == "Synthetic camera (built-in renderer)"


def test_summarize_modes() -> None:
    m = discovery.CameraMode
    modes = [m("MJPG", 1280, 720, [60.0, 30.0]), m("MJPG", 1920, 1080, [30.0]), m("YUYV", 640, 480, [30.0])]
    assert discovery.summarize_modes(modes) == "MJPG 1920x1080@30, 1280x720@60; YUYV 640x480@30"


# --- CLI ----------------------------------------------------------------------------------------


def test_cli_cameras_json(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["cameras", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert isinstance(data, list)
    synth = [c for c in data if c["device"] == "synthetic"]
    assert len(synth) == 1 and synth[0]["name"] == "Synthetic camera (built-in renderer)"
    assert {"index", "device", "name", "driver", "bus", "modes"} <= set(synth[0])


def test_cli_cameras_table(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from posedetector.commands import cameras

    monkeypatch.setattr(cameras, "list_cameras", lambda: [discovery.synthetic_camera()])
    assert cli.main(["cameras"]) == 0
    out = capsys.readouterr().out
    assert "Synthetic camera (built-in renderer)" in out
    assert "No cameras found" in out and "--source synthetic" in out

    cams = [
        discovery.CameraInfo(
            0,
            "/dev/video0",
            "HD Pro Webcam C920",
            "uvcvideo",
            "usb-1",
            [discovery.CameraMode("MJPG", 1920, 1080, [30.0])],
        ),
        discovery.synthetic_camera(),
    ]
    table = cameras.format_table(cams)
    assert "/dev/video0" in table and "MJPG 1920x1080@30" in table and "No cameras found" not in table


def test_query_modes_enumeration_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """Drive the ENUM_FMT / FRAMESIZES / FRAMEINTERVALS loops with a fake kernel filling the buffers."""
    mjpg, yuyv = discovery.str_to_fourcc("MJPG"), discovery.str_to_fourcc("YUYV")
    formats = [mjpg, yuyv]
    sizes = {mjpg: [(1920, 1080), (1280, 720)], yuyv: [(640, 480)]}
    rates = {(1920, 1080): [(1, 30)], (1280, 720): [(1, 60), (1, 30)], (640, 480): [(1, 30)]}

    def fake_ioctl(fd: int, request: int, buf: bytearray) -> bool:
        if request == discovery.VIDIOC_ENUM_FMT:
            index, buf_type = struct.unpack_from("=II", buf)
            if index >= len(formats):
                return False
            struct.pack_into("=III32sI", buf, 0, index, buf_type, 0, b"desc", formats[index])
        elif request == discovery.VIDIOC_ENUM_FRAMESIZES:
            index, pixfmt = struct.unpack_from("=II", buf)
            if index >= len(sizes[pixfmt]):
                return False
            struct.pack_into("=IIIII", buf, 0, index, pixfmt, 1, *sizes[pixfmt][index])
        elif request == discovery.VIDIOC_ENUM_FRAMEINTERVALS:
            index, pixfmt, w, h = struct.unpack_from("=IIII", buf)
            if index >= len(rates[(w, h)]):
                return False
            struct.pack_into("=IIIIIII", buf, 0, index, pixfmt, w, h, 1, *rates[(w, h)][index])
        else:
            raise AssertionError(hex(request))
        return True

    monkeypatch.setattr(discovery, "_ioctl", fake_ioctl)
    m = discovery.CameraMode
    assert discovery.query_modes(fd=-1) == [
        m("MJPG", 1920, 1080, [30.0]),
        m("MJPG", 1280, 720, [60.0, 30.0]),
        m("YUYV", 640, 480, [30.0]),
    ]


def test_list_cameras_node_that_is_not_v4l2(tmp_path: Path) -> None:
    sysfs = _fake_sysfs(tmp_path)
    dev = tmp_path / "dev"
    dev.mkdir()
    (dev / "video0").write_bytes(b"")  # opens, but QUERYCAP fails (ENOTTY): fall back to sysfs
    cams = discovery.list_cameras(sysfs_root=sysfs, dev_root=dev)
    assert cams[0].device == str(dev / "video0") and "sysfs" in cams[0].note
