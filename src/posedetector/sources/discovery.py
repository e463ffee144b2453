"""Find cameras: V4L2 nodes (sysfs + ioctls), Raspberry Pi CSI cameras and the synthetic camera.

The V4L2 struct packing/unpacking is done by small pure functions (``decode_*``/``pack_*``) so it
can be tested with byte buffers laid out like the kernel fills them (``linux/videodev2.h``).
"""

from __future__ import annotations

import errno
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

# --- ioctl numbers (asm-generic/ioctl.h) ---------------------------------------------------------

_IOC_NRBITS, _IOC_TYPEBITS, _IOC_SIZEBITS = 8, 8, 14
_IOC_NRSHIFT = 0
_IOC_TYPESHIFT = _IOC_NRSHIFT + _IOC_NRBITS
_IOC_SIZESHIFT = _IOC_TYPESHIFT + _IOC_TYPEBITS
_IOC_DIRSHIFT = _IOC_SIZESHIFT + _IOC_SIZEBITS
_IOC_WRITE, _IOC_READ = 1, 2


def _ioc(direction: int, type_char: str, nr: int, size: int) -> int:
    return (
        (direction << _IOC_DIRSHIFT)
        | (ord(type_char) << _IOC_TYPESHIFT)
        | (nr << _IOC_NRSHIFT)
        | (size << _IOC_SIZESHIFT)
    )


def _IOR(type_char: str, nr: int, size: int) -> int:  # noqa: N802 - mirrors the C macro
    return _ioc(_IOC_READ, type_char, nr, size)


def _IOWR(type_char: str, nr: int, size: int) -> int:  # noqa: N802 - mirrors the C macro
    return _ioc(_IOC_READ | _IOC_WRITE, type_char, nr, size)


# --- struct layouts (native byte order, as the kernel fills them) --------------------------------

# v4l2_capability: driver[16] card[32] bus_info[32] version capabilities device_caps reserved[3]
CAPABILITY = struct.Struct("=16s32s32sIII3I")
# v4l2_fmtdesc: index type flags description[32] pixelformat mbus_code reserved[3]
FMTDESC = struct.Struct("=III32sII3I")
# v4l2_frmsizeenum: index pixel_format type union{discrete{w,h} | stepwise{6 u32}} reserved[2]
FRMSIZEENUM = struct.Struct("=III6I2I")
# v4l2_frmivalenum: index pixel_format width height type union{fract | stepwise{3 fract}} reserved[2]
FRMIVALENUM = struct.Struct("=IIIII6I2I")

assert (CAPABILITY.size, FMTDESC.size, FRMSIZEENUM.size, FRMIVALENUM.size) == (104, 64, 44, 52)

VIDIOC_QUERYCAP = _IOR("V", 0, CAPABILITY.size)
VIDIOC_ENUM_FMT = _IOWR("V", 2, FMTDESC.size)
VIDIOC_ENUM_FRAMESIZES = _IOWR("V", 74, FRMSIZEENUM.size)
VIDIOC_ENUM_FRAMEINTERVALS = _IOWR("V", 75, FRMIVALENUM.size)

V4L2_CAP_VIDEO_CAPTURE = 0x00000001
V4L2_CAP_VIDEO_CAPTURE_MPLANE = 0x00001000
V4L2_CAP_META_CAPTURE = 0x00800000
V4L2_CAP_DEVICE_CAPS = 0x80000000
V4L2_BUF_TYPE_VIDEO_CAPTURE = 1
V4L2_BUF_TYPE_VIDEO_CAPTURE_MPLANE = 9
V4L2_FRMSIZE_TYPE_DISCRETE, V4L2_FRMSIZE_TYPE_CONTINUOUS, V4L2_FRMSIZE_TYPE_STEPWISE = 1, 2, 3
V4L2_FRMIVAL_TYPE_DISCRETE = 1

# Drivers of Raspberry Pi CSI receivers: their nodes deliver raw sensor data, use Picamera2 instead.
_PI_CSI_DRIVERS = {"unicam", "rp1-cfe"}
# Bounds on enumeration loops in case a driver never answers EINVAL.
_MAX_ENUM = 256


def fourcc_to_str(code: int) -> str:
    """``0x47504A4D`` -> ``"MJPG"``."""
    return bytes((code >> (8 * i)) & 0xFF for i in range(4)).decode("latin-1").rstrip("\0 ")


def str_to_fourcc(text: str) -> int:
    """``"MJPG"`` -> ``0x47504A4D``."""
    b = text.encode("latin-1").ljust(4)[:4]
    return b[0] | (b[1] << 8) | (b[2] << 16) | (b[3] << 24)


def _cstr(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace").strip()


@dataclass(frozen=True)
class V4L2Capability:
    """Decoded ``struct v4l2_capability``."""

    driver: str
    card: str
    bus_info: str
    version: int
    capabilities: int
    device_caps: int

    @property
    def node_caps(self) -> int:
        """Capabilities of this node (``device_caps`` when the driver fills it)."""
        return self.device_caps if self.capabilities & V4L2_CAP_DEVICE_CAPS else self.capabilities

    @property
    def is_capture(self) -> bool:
        return bool(self.node_caps & (V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_VIDEO_CAPTURE_MPLANE))

    @property
    def buf_type(self) -> int:
        if self.node_caps & V4L2_CAP_VIDEO_CAPTURE:
            return V4L2_BUF_TYPE_VIDEO_CAPTURE
        return V4L2_BUF_TYPE_VIDEO_CAPTURE_MPLANE


def decode_capability(buf: bytes) -> V4L2Capability:
    driver, card, bus, version, caps, device_caps, *_ = CAPABILITY.unpack(bytes(buf))
    return V4L2Capability(_cstr(driver), _cstr(card), _cstr(bus), version, caps, device_caps)


def pack_fmtdesc(index: int, buf_type: int = V4L2_BUF_TYPE_VIDEO_CAPTURE) -> bytearray:
    return bytearray(FMTDESC.pack(index, buf_type, 0, b"", 0, 0, 0, 0, 0))


def decode_fmtdesc(buf: bytes) -> tuple[int, str, str]:
    """-> (index, fourcc, description)."""
    index, _type, _flags, desc, pixfmt, *_ = FMTDESC.unpack(bytes(buf))
    return index, fourcc_to_str(pixfmt), _cstr(desc)


def pack_frmsizeenum(index: int, pixel_format: int) -> bytearray:
    return bytearray(FRMSIZEENUM.pack(index, pixel_format, 0, *([0] * 8)))


def decode_frmsizeenum(buf: bytes) -> tuple[int, list[tuple[int, int]]]:
    """-> (type, sizes): one size when discrete, (min, max) for stepwise/continuous ranges."""
    _index, _pixfmt, kind, *u = FRMSIZEENUM.unpack(bytes(buf))
    if kind == V4L2_FRMSIZE_TYPE_DISCRETE:
        return kind, [(u[0], u[1])]
    min_w, max_w, _step_w, min_h, max_h, _step_h = u[:6]
    return kind, sorted({(min_w, min_h), (max_w, max_h)})


def pack_frmivalenum(index: int, pixel_format: int, width: int, height: int) -> bytearray:
    return bytearray(FRMIVALENUM.pack(index, pixel_format, width, height, 0, *([0] * 8)))


def _fps(num: int, den: int) -> float | None:
    return round(den / num, 3) if num > 0 and den > 0 else None


def decode_frmivalenum(buf: bytes) -> tuple[int, list[float]]:
    """-> (type, fps values): one when discrete, fastest and slowest for stepwise/continuous."""
    _index, _pixfmt, _w, _h, kind, *u = FRMIVALENUM.unpack(bytes(buf))
    if kind == V4L2_FRMIVAL_TYPE_DISCRETE:
        f = _fps(u[0], u[1])
        return kind, [f] if f else []
    fastest, slowest = _fps(u[0], u[1]), _fps(u[2], u[3])
    return kind, sorted({f for f in (fastest, slowest) if f}, reverse=True)


# --- discovery ------------------------------------------------------------------------------------


class CameraMode(NamedTuple):
    """One capture mode: pixel format, size and the frame rates offered at that size."""

    fourcc: str
    width: int
    height: int
    fps: list[float]


@dataclass
class CameraInfo:
    """One camera a user can pass to ``--source`` (``device``)."""

    index: int | None
    device: str
    name: str
    driver: str = ""
    bus: str = ""
    modes: list[CameraMode] = field(default_factory=list)
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "device": self.device,
            "name": self.name,
            "driver": self.driver,
            "bus": self.bus,
            "modes": [m._asdict() for m in self.modes],
            "note": self.note,
        }


def synthetic_camera() -> CameraInfo:
    """The always-available built-in camera."""
    return CameraInfo(
        index=None,
        device="synthetic",
        name="Synthetic camera (built-in renderer)",
        driver="posedetector",
        bus="built-in",
        note="always available; any size and frame rate",
    )


def _ioctl(fd: int, request: int, buf: bytearray) -> bool:
    """Run an in/out ioctl; False on EINVAL (the V4L2 end-of-enumeration signal)."""
    import fcntl

    try:
        fcntl.ioctl(fd, request, buf, True)
    except OSError as e:
        if e.errno in (errno.EINVAL, errno.ENOTTY):
            return False
        raise
    return True


def query_modes(fd: int, buf_type: int = V4L2_BUF_TYPE_VIDEO_CAPTURE) -> list[CameraMode]:
    """Enumerate formats, sizes and frame intervals of an open V4L2 node."""
    modes: list[CameraMode] = []
    for fi in range(_MAX_ENUM):
        buf = pack_fmtdesc(fi, buf_type)
        if not _ioctl(fd, VIDIOC_ENUM_FMT, buf):
            break
        fourcc = decode_fmtdesc(buf)[1]
        pixfmt = str_to_fourcc(fourcc)
        for si in range(_MAX_ENUM):
            sbuf = pack_frmsizeenum(si, pixfmt)
            if not _ioctl(fd, VIDIOC_ENUM_FRAMESIZES, sbuf):
                break
            kind, sizes = decode_frmsizeenum(sbuf)
            for w, h in sizes:
                modes.append(CameraMode(fourcc, w, h, _query_fps(fd, pixfmt, w, h)))
            if kind != V4L2_FRMSIZE_TYPE_DISCRETE:
                break
    return modes


def _query_fps(fd: int, pixfmt: int, width: int, height: int) -> list[float]:
    rates: list[float] = []
    for ii in range(_MAX_ENUM):
        buf = pack_frmivalenum(ii, pixfmt, width, height)
        if not _ioctl(fd, VIDIOC_ENUM_FRAMEINTERVALS, buf):
            break
        kind, fps = decode_frmivalenum(buf)
        rates.extend(fps)
        if kind != V4L2_FRMIVAL_TYPE_DISCRETE:
            break
    return sorted(set(rates), reverse=True)


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text(errors="replace").strip()
    except OSError:
        return None


def _sysfs_driver_bus(entry: Path) -> tuple[str, str]:
    dev = entry / "device"
    driver = os.path.basename(os.path.realpath(dev / "driver")) if (dev / "driver").exists() else ""
    bus = ""
    if dev.exists():
        sub = dev / "subsystem"
        subsystem = os.path.basename(os.path.realpath(sub)) if sub.exists() else ""
        name = os.path.basename(os.path.realpath(dev))
        bus = f"{subsystem}-{name}" if subsystem else name
    return driver, bus


def _probe_v4l2(device: Path) -> tuple[V4L2Capability, list[CameraMode]]:
    """QUERYCAP (and the modes, for capture nodes) of a /dev node; raises OSError if it cannot open."""
    import fcntl

    fd = os.open(device, os.O_RDWR | os.O_NONBLOCK)
    try:
        buf = bytearray(CAPABILITY.size)
        fcntl.ioctl(fd, VIDIOC_QUERYCAP, buf, True)
        cap = decode_capability(buf)
        modes = query_modes(fd, cap.buf_type) if cap.is_capture else []
        return cap, modes
    finally:
        os.close(fd)


def _v4l2_cameras(sysfs_root: Path, dev_root: Path) -> list[CameraInfo]:
    if not sysfs_root.is_dir():
        return []
    entries = []
    for entry in sysfs_root.iterdir():
        m = re.fullmatch(r"video(\d+)", entry.name)
        if m:
            entries.append((int(m.group(1)), entry))
    cams: list[CameraInfo] = []
    for number, entry in sorted(entries):
        device = dev_root / entry.name
        name = _read_text(entry / "name") or entry.name
        driver, bus = _sysfs_driver_bus(entry)
        note = ""
        try:
            cap, modes = _probe_v4l2(device)
        except OSError as e:
            # Cannot open the node: guess from sysfs. UVC cameras expose their metadata node with index 1.
            sys_index = _read_text(entry / "index")
            if sys_index not in (None, "0"):
                continue
            if e.errno == errno.EACCES:
                reason = "permission denied: add yourself to the 'video' group"
            else:
                reason = (e.strerror or str(e)).lower()
            note = f"cannot open {device} ({reason}); capture support guessed from sysfs, modes unknown"
            modes = []
        else:
            if not cap.is_capture:
                continue
            name = name if name != entry.name else (cap.card or name)
            driver = cap.driver or driver
            bus = cap.bus_info or bus
        if driver in _PI_CSI_DRIVERS:
            note = "Raspberry Pi CSI receiver (raw sensor data): use --source picamera2 instead"
        cams.append(CameraInfo(number, str(device), name, driver, bus, modes, note))
    return cams


def _pi_cameras() -> list[CameraInfo]:
    try:
        from picamera2 import Picamera2  # type: ignore[import-not-found]
    except Exception:  # noqa: BLE001 - absent or broken picamera2 just means "no Pi cameras"
        return []
    try:
        infos = Picamera2.global_camera_info()
    except Exception:  # noqa: BLE001
        return []
    cams = []
    for n, info in enumerate(infos):
        model = str(info.get("Model", "unknown"))
        cams.append(
            CameraInfo(
                index=n,
                device=f"picamera2:{n}",
                name=f"Raspberry Pi camera {model}",
                driver="libcamera",
                bus=str(info.get("Id", "")),
                note="modes are listed by 'rpicam-hello --list-cameras'",
            )
        )
    return cams


def list_cameras(
    sysfs_root: str | Path = "/sys/class/video4linux", dev_root: str | Path = "/dev"
) -> list[CameraInfo]:
    """V4L2 capture devices, then Pi CSI cameras (if Picamera2 is importable), then the synthetic camera."""
    cams = _v4l2_cameras(Path(sysfs_root), Path(dev_root))
    cams.extend(_pi_cameras())
    cams.append(synthetic_camera())
    return cams


def summarize_modes(modes: list[CameraMode], per_format: int = 4) -> str:
    """``"MJPG 1920x1080@30, 1280x720@60 ...; YUYV 640x480@30"`` (largest sizes first, max fps each)."""
    by_fmt: dict[str, list[CameraMode]] = {}
    for m in modes:
        by_fmt.setdefault(m.fourcc, []).append(m)
    parts = []
    for fourcc, ms in by_fmt.items():
        ms = sorted(ms, key=lambda m: (m.width * m.height, m.width), reverse=True)
        items = [f"{m.width}x{m.height}" + (f"@{max(m.fps):g}" if m.fps else "") for m in ms[:per_format]]
        more = " ..." if len(ms) > per_format else ""
        parts.append(f"{fourcc} " + ", ".join(items) + more)
    return "; ".join(parts)
