"""A simulated board on a pseudo-terminal, for end-to-end tests of the real serial path.

The driver opens the pty's slave (``/dev/pts/N``) as it would ``/dev/ttyACM0``; a thread serves
the master side with a :class:`~posedetector.pantilt.sim.device.SimDevice`. Like an Arduino, the device
reboots when the port is opened (it notices the slave side opening and closing) and sends its
banner after ``boot_s``. :meth:`PtySimulator.unplug` closes the master, so the driver's next read
or write fails exactly as with a pulled USB cable (EIO).

Run ``python -m posedetector.pantilt.sim.pty line`` (or ``maestro``) to get a port to try by hand.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import threading
import time
import tty

from posedetector.pantilt.sim.device import SimDevice, make_device


class PtySimulator:
    """Serve ``device`` on a new pty until :meth:`stop`; the port to open is :attr:`port`."""

    def __init__(
        self, device: SimDevice, boot_s: float | None = None, reset_on_open: bool | None = None
    ) -> None:
        # An Arduino resets when the port opens and boots for a while; a Maestro (native USB) does neither.
        arduino_like = device.kind == "line"
        self.device = device
        self.boot_s = (0.05 if arduino_like else 0.0) if boot_s is None else boot_s
        self.reset_on_open = arduino_like if reset_on_open is None else reset_on_open
        self.opens = 0
        self._lock = threading.Lock()
        master, slave = os.openpty()
        tty.setraw(master)
        self.port = os.ttyname(slave)
        # Only the driver may hold the slave: with ours closed, the master reports hang-up until it opens.
        os.close(slave)
        self._master: int | None = master
        self._stop = threading.Event()
        self._unplug = threading.Event()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"pty-sim {self.port}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        poller = select.poll()
        fd = self._master
        assert fd is not None
        poller.register(fd, select.POLLIN)
        try:
            self._loop(poller, fd)
        finally:
            # Only this thread closes the master, so its fd number is never reused under the poller.
            self._master = None
            with contextlib.suppress(OSError):
                os.close(fd)
            self._closed.set()

    def _loop(self, poller: select.poll, fd: int) -> None:
        connected = False
        boot_at: float | None = None
        while not (self._stop.is_set() or self._unplug.is_set()):
            events = poller.poll(5)
            if self._unplug.is_set():
                return
            hup = any(ev & select.POLLHUP for _, ev in events)
            if connected and any(ev & select.POLLIN for _, ev in events):
                # Read before acting on a hang-up: the host's last bytes (a "relax") precede its close.
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    data = b""  # EIO: the slave closed and nothing was left
                if data and boot_at is None:
                    with self._lock:
                        reply = self.device.feed(data)
                        gone = self.device.unplugged
                    if gone:
                        return
                    if not hup and not self._send(fd, reply):
                        return
            if hup:
                if connected:
                    connected, boot_at = False, None
                    if self.reset_on_open:
                        with self._lock:
                            self.device.reset()
                time.sleep(0.002)
                continue
            if not connected:
                connected = True
                self.opens += 1
                boot_at = time.monotonic() + self.boot_s
            if boot_at is not None and time.monotonic() >= boot_at:
                boot_at = None
                with self._lock:
                    hello = self.device.on_open() if self.reset_on_open or self.opens == 1 else b""
                if not self._send(fd, hello):
                    return

    @staticmethod
    def _send(fd: int, data: bytes) -> bool:
        try:
            if data:
                os.write(fd, data)
        except OSError:
            return False
        return True

    def unplug(self) -> None:
        """Pull the cable: close the master so the driver's port fails with EIO; returns once closed."""
        self._unplug.set()
        self._closed.wait(timeout=2)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def __enter__(self) -> PtySimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Serve a simulated pan-tilt board on a pty until Ctrl+C.")
    p.add_argument("kind", choices=["maestro", "line"])
    args = p.parse_args(argv)
    with PtySimulator(make_device(args.kind)) as sim:
        print(f"simulated {args.kind} board on {sim.port} (Ctrl+C stops)", flush=True)
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
