"""``posedetector follow``: eye-in-hand following with a pan-tilt unit over serial."""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from posedetector.app.sinks import JsonlSink
from posedetector.commands.common import (
    add_source_args,
    add_tag_args,
    camera_model,
    camera_settings,
    tag_settings,
)
from posedetector.errors import InputError
from posedetector.markers.detector import REFINEMENTS
from posedetector.pantilt import PROTOCOLS, make_driver
from posedetector.pantilt.axes import AxisCalibration
from posedetector.pantilt.base import PanTilt
from posedetector.pantilt.controller import ControllerConfig, FollowController
from posedetector.pantilt.errors import PanTiltConfigError, PanTiltError
from posedetector.pantilt.follow_loop import FollowLoop, FollowStep, safe_stop
from posedetector.pantilt.sim.device import SimClock
from posedetector.pipeline import PosePipeline
from posedetector.sim.pantilt_scene import PanTiltCameraSource, PanTiltScene, follow_camera
from posedetector.sources import FrameSource, make_source

ORDER = 30


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "follow",
        help="keep a marker at an offset by turning a pan-tilt unit (eye-in-hand)",
        description="Follow a marker with a camera on a pan-tilt unit (Pololu Maestro or the line-protocol "
        "firmware in firmware/). With --source synthetic no other flag is needed: the synthetic camera rides "
        "a simulated pan-tilt (sim://maestro) and sees the view from the angles the board reports.",
    )
    add_source_args(p)
    p.add_argument("--calib", help="calibration file; the synthetic camera supplies its own")
    add_tag_args(p)
    p.add_argument("--refine", choices=list(REFINEMENTS), default="subpix", help="corner refinement")
    g = p.add_argument_group("pan-tilt")
    g.add_argument(
        "--pantilt",
        metavar="URL",
        help="serial port (/dev/ttyACM0), socket://HOST:PORT, or a simulated board: sim://maestro, "
        "sim://line (default with --source synthetic: sim://maestro)",
    )
    g.add_argument("--protocol", choices=list(PROTOCOLS), help="maestro or line (implied by sim:// URLs)")
    g.add_argument("--baud", type=int, help="baud rate (default: 115200 line, 9600 maestro)")
    g.add_argument(
        "--banner-timeout",
        type=float,
        default=3.5,
        metavar="S",
        help="line protocol: how long to wait for the board's banner after opening (default 3.5)",
    )
    g.add_argument("--pan-channel", type=int, default=0, help="Maestro channel of the pan servo (default 0)")
    g.add_argument(
        "--tilt-channel", type=int, default=1, help="Maestro channel of the tilt servo (default 1)"
    )
    g.add_argument(
        "--pan-us", metavar="MIN,CENTRE,MAX", help="pan pulses at -90,0,+90 deg (default 1000,1500,2000)"
    )
    g.add_argument("--tilt-us", metavar="MIN,CENTRE,MAX", help="tilt pulses at -90,0,+90 deg")
    g.add_argument("--pan-invert", action="store_true", help="the pan servo turns the other way")
    g.add_argument("--tilt-invert", action="store_true", help="the tilt servo turns the other way")
    g.add_argument(
        "--pan-limits",
        metavar="MIN,MAX",
        help="pan soft limits in deg, e.g. --pan-limits=-60,60 (default -90,90)",
    )
    g.add_argument(
        "--tilt-limits",
        metavar="MIN,MAX",
        help="tilt soft limits in deg, e.g. --tilt-limits=-45,45 (default -90,90)",
    )
    c = p.add_argument_group("control")
    c.add_argument(
        "--target-x", type=float, default=0.0, metavar="MM", help="marker offset right of the axis"
    )
    c.add_argument("--target-y", type=float, default=0.0, metavar="MM", help="marker offset below the axis")
    c.add_argument(
        "--target-z", type=float, metavar="MM", help="desired distance: reported as distance error"
    )
    c.add_argument("--follow-id", type=int, help="marker id to follow (default: the first one seen)")
    c.add_argument("--gain", type=float, default=0.5, help="fraction of the error corrected per frame")
    c.add_argument("--rate", type=float, default=90.0, metavar="DEG/S", help="slew rate limit (default 90)")
    c.add_argument("--accel", type=float, default=400.0, metavar="DEG/S2", help="acceleration limit")
    c.add_argument("--home-rate", type=float, default=20.0, metavar="DEG/S", help="homing speed (default 20)")
    c.add_argument("--servo-lag-ms", type=float, default=60.0, help="servo lag for latency compensation")
    c.add_argument(
        "--capture-latency-ms", type=float, default=30.0, help="exposure to frame arrival, real cameras"
    )
    c.add_argument(
        "--sim-latency-frames", type=int, default=2, help="frames of pipeline delay simulated (synthetic)"
    )
    c.add_argument("--relax-when-idle", action="store_true", help="stop the pulses once homed after a loss")
    c.add_argument(
        "--on-exit",
        choices=["home", "relax", "hold"],
        default="home",
        help="what the servos do when following stops (default home, at the home rate)",
    )
    p.add_argument(
        "--jsonl", metavar="PATH|-", help="write one JSON object per frame to PATH, or - for stdout"
    )
    p.add_argument("--max-frames", type=int, help="stop after N frames")
    p.set_defaults(func=run)


def _axis(args: argparse.Namespace, name: str) -> AxisCalibration:
    us = getattr(args, f"{name}_us")
    lim = getattr(args, f"{name}_limits")
    kwargs: dict = {"channel": getattr(args, f"{name}_channel"), "invert": getattr(args, f"{name}_invert")}
    if us:
        kwargs["us_min"], kwargs["us_centre"], kwargs["us_max"] = AxisCalibration.parse_pulses(
            us, f"--{name}-us"
        )
    if lim:
        kwargs["min_deg"], kwargs["max_deg"] = AxisCalibration.parse_limits(lim, f"--{name}-limits")
        kwargs["home_deg"] = min(max(0.0, kwargs["min_deg"]), kwargs["max_deg"])
    return AxisCalibration(name=name, **kwargs)


class FollowConsole:
    """One status line, redrawn in place on a terminal (a line per second otherwise)."""

    def __init__(self, stream: TextIO | None = None, title: str = "") -> None:
        self.stream = stream or sys.stdout
        self.title = title
        self.tty = self.stream.isatty()
        self._last = -1.0

    def __call__(self, step: FollowStep) -> None:
        f = step.result.frame
        if not self.tty and f.timestamp_s - self._last < 1.0 and self._last >= 0:
            return
        self._last = f.timestamp_s
        pan, tilt = step.pantilt_deg
        pos = "relaxed" if pan is None or tilt is None else f"pan {pan:+7.2f} tilt {tilt:+7.2f} deg"
        err = step.output.bearing_error_deg
        e = "no marker" if err is None else f"bearing error {err[0]:+6.2f} {err[1]:+6.2f} deg"
        d = step.output.distance_error_mm
        dist = "" if d is None else f"  distance error {d:+7.1f} mm"
        line = (
            f"{self.title}  frame {f.index}  t={f.timestamp_s:7.2f}s  {step.output.state.value.upper():5s}  "
            f"{pos}  {e}{dist}  (Ctrl+C stops)"
        )
        self.stream.write(("\r\x1b[K" + line) if self.tty else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def run(args: argparse.Namespace) -> int:
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames} must be at least 1")
    synthetic = _is_synthetic(args.source)
    url = args.pantilt or ("sim://maestro" if synthetic else None)
    if url is None:
        raise PanTiltConfigError("give --pantilt PORT (e.g. /dev/ttyACM0) and --protocol maestro|line")
    protocol = args.protocol
    if protocol is None and url.startswith("sim://"):
        protocol = url[len("sim://") :].split("?", 1)[0]
    if protocol is None:
        raise PanTiltConfigError(f"give --protocol maestro or --protocol line for {url}")
    if args.sim_latency_frames < 0:
        raise InputError("--sim-latency-frames must be >= 0")
    config = ControllerConfig(
        gain=args.gain,
        rate_dps=args.rate,
        accel_dps2=args.accel,
        home_rate_dps=args.home_rate,
        servo_lag_s=args.servo_lag_ms / 1000.0,
        target_x_mm=args.target_x,
        target_y_mm=args.target_y,
        target_z_mm=args.target_z,
    )
    pan, tilt = _axis(args, "pan"), _axis(args, "tilt")
    extra = {}
    if protocol == "line":
        if args.banner_timeout <= 0:
            raise InputError("--banner-timeout must be positive")
        # Listen first (an AVR board resets when the port opens), then ask once with HELLO.
        extra = {"banner_wait_s": 0.7 * args.banner_timeout, "hello_wait_s": 0.3 * args.banner_timeout}
    driver = make_driver(protocol, url, pan, tilt, baudrate=args.baud, **extra)
    loop: FollowLoop | None = None
    stopped = False
    try:
        driver.open()
        source = _make_source(args, driver)
        with source:
            info = source.info
            processor = _pipeline(args, source)
            loop = FollowLoop(
                source,
                processor,
                driver,
                FollowController(config, pan, tilt),
                follow_id=args.follow_id,
                latency_frames=args.sim_latency_frames if isinstance(source, PanTiltCameraSource) else 0,
                # The synthetic camera "exposes" when it reads the angles back, just before it renders.
                capture_latency_s=0.0 if synthetic else args.capture_latency_ms / 1000.0,
                relax_when_idle=args.relax_when_idle,
            )
            loop.start()
            sink = JsonlSink(args.jsonl) if args.jsonl else FollowConsole(title=info.description)
            if args.jsonl and args.jsonl != "-":
                print(
                    f"posedetector: following with {info.description} and {url}, writing {args.jsonl}",
                    file=sys.stderr,
                )
            try:
                for step in loop.steps(args.max_frames):
                    sink(step)
            except KeyboardInterrupt:
                stopped = True
            except PanTiltError:
                raise  # handled below: the link itself may be gone
            except Exception:
                # Camera gone, reader gone, anything else: the servos still get --on-exit.
                loop.stop(args.on_exit)
                raise
            finally:
                sink.close()
            done = loop.stop(args.on_exit)
    except PanTiltError as e:
        if not driver.is_open:
            raise  # never reached the board: there is nothing to say about the servos
        # The fault first, then what could still be done for the servos.
        raise type(e)(f"{e}; {_safe_after_fault(driver, e)}") from None
    except KeyboardInterrupt:
        stopped = True
        done = loop.stop(args.on_exit) if loop else "servos left as they were"
    finally:
        driver.close()
    if stopped:
        print(f"\nposedetector: stopped; {done}", file=sys.stderr)
    return 0


def _safe_after_fault(driver: PanTilt, error: PanTiltError) -> str:
    if not error.link_ok or not driver.is_open:
        return "servos left as they were (no link)"
    return safe_stop(driver, "relax", 0.0)


def _is_synthetic(source: str) -> bool:
    """The synthetic marker camera (rides the pan-tilt); ``synthetic-board`` is not it."""
    spec = source.strip()
    return spec == "synthetic" or spec.startswith("synthetic:")


def _make_source(args: argparse.Namespace, driver: PanTilt) -> FrameSource:
    settings = camera_settings(args, realtime_default=args.jsonl is None)  # validates the mode flags
    if not _is_synthetic(args.source):
        return make_source(settings)
    width, height = (settings.width, settings.height) if settings.width else (640, 480)
    seed = 0
    if ":" in args.source:
        try:
            seed = int(args.source.split(":", 1)[1])
        except ValueError:
            raise InputError(
                f"bad synthetic source {args.source!r}: use 'synthetic' or 'synthetic:SEED'"
            ) from None
    scene = PanTiltScene(follow_camera(width, height), fps=settings.fps or 30.0, seed=seed)
    sim = driver.simulator
    clock = None
    if sim is not None:
        # A simulated board shares the scene's simulated time: no waiting, the same result every run.
        clock = SimClock()
        sim.clock = clock
    # A board on the wall clock (real or on a pty) must see the frames at the real frame rate.
    realtime = args.realtime if args.realtime is not None else sim is None
    return PanTiltCameraSource(scene, driver.position, clock=clock, realtime=realtime)


def _pipeline(args: argparse.Namespace, source: FrameSource) -> PosePipeline:
    hints = source.hints
    camera = camera_model(args.calib, source)
    tags = tag_settings(args, hints.dictionary, hints.marker_mm, hints.marker_sizes_mm)
    return PosePipeline(camera, tags, args.refine)
