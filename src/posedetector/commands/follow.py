"""``posedetector follow``: eye-in-hand following with a pan-tilt unit over serial."""

from __future__ import annotations

import argparse
import contextlib
import sys

from posedetector.app import resolve
from posedetector.app.follow_session import (
    FollowConfig,
    FollowConsole,
    FollowSession,
    controller_config,
    protocol_of,
    signals_stop,
)
from posedetector.app.sinks import JsonlSink
from posedetector.commands.common import (
    add_source_args,
    add_tag_args,
    camera_settings,
    tag_settings,
)
from posedetector.errors import InputError
from posedetector.geometry.camera_model import CameraModel
from posedetector.io.files import refuse_outputs_over_inputs
from posedetector.io.settings import TagSettings
from posedetector.markers.detector import REFINEMENTS
from posedetector.pantilt import PROTOCOLS
from posedetector.pantilt.axes import AxisCalibration
from posedetector.pantilt.errors import PanTiltConfigError, PanTiltError
from posedetector.sources import FrameSource, make_source
from posedetector.sources.base import SourceInfo
from posedetector.sources.spec import SourceSpec, is_synthetic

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


def run(args: argparse.Namespace) -> int:
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames} must be at least 1")
    # the synthetic camera rides the simulated head; a malformed seed is refused here, in one line
    spec = SourceSpec.parse(args.source) if is_synthetic(args.source) else None
    synthetic = spec is not None
    url = args.pantilt or ("sim://maestro" if synthetic else None)
    if url is None:
        raise PanTiltConfigError("give --pantilt PORT (e.g. /dev/ttyACM0) and --protocol maestro|line")
    protocol = args.protocol or protocol_of(url)
    if protocol is None:
        raise PanTiltConfigError(f"give --protocol maestro or --protocol line for {url}")
    # Every number is checked (finite, in range) by the app layer: controller_config, FollowConfig.
    controller = controller_config(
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
    refuse_outputs_over_inputs([("--jsonl", args.jsonl)], [("--calib", args.calib)])
    camera = camera_settings(args, realtime_default=args.jsonl is None)  # validates the mode flags
    config = FollowConfig(
        url,
        protocol,
        camera,
        synthetic_seed=spec.number if spec is not None else None,
        baud=args.baud,
        pan=pan,
        tilt=tilt,
        controller=controller,
        refine=args.refine,
        follow_id=args.follow_id,
        banner_timeout_s=args.banner_timeout,
        sim_latency_frames=args.sim_latency_frames,
        capture_latency_s=args.capture_latency_ms / 1000.0,
        relax_when_idle=args.relax_when_idle,
        realtime=args.realtime,
        exit_action=args.on_exit,
    )

    def pose_setup(source: FrameSource, info: SourceInfo) -> tuple[CameraModel, TagSettings, str]:
        hints = source.hints
        tags = tag_settings(args, hints.dictionary, hints.marker_mm, hints.marker_sizes_mm)
        return resolve.camera_model(args.calib, source), tags, ""

    session = FollowSession(config, make_source, pose_setup)
    interrupted = False
    with signals_stop(session):  # Ctrl+C, SIGTERM and SIGHUP alike
        try:
            info = session.open()
            sink = JsonlSink(args.jsonl) if args.jsonl else FollowConsole(title=info.description)
            if args.jsonl and args.jsonl != "-":
                print(
                    f"posedetector: following with {info.description} and {url}, writing {args.jsonl}",
                    file=sys.stderr,
                )
            try:
                for step in session.steps(args.max_frames):
                    try:
                        sink(step)
                    except OSError:
                        if not session.halted:
                            raise
                        break  # SIGHUP: the terminal went with it; the stop is under way
            except PanTiltError:
                raise  # the session said what it could still do for the servos
            except Exception:
                # Camera gone, reader gone, anything else: the servos still get --on-exit.
                session.stop()
                raise
            finally:
                with contextlib.suppress(OSError):  # a hung-up terminal cannot take the last line
                    sink.close()
            interrupted = session.halted  # Ctrl+C during an exchange ended the loop
            done = session.stop()
        except KeyboardInterrupt:
            interrupted = True
            done = session.stop() if session.started else "servos left as they were"
        finally:
            session.close()
    if interrupted:
        # Ctrl+C, SIGTERM and SIGHUP alike: exit 0, a stop asked for; after SIGHUP the terminal may be gone.
        with contextlib.suppress(OSError):
            print(f"\nposedetector: stopped; {done}", file=sys.stderr)
    return 0
