"""The pan-tilt port and protocol form: the simulated boards, the serial ports found, or any port or URL."""

from __future__ import annotations

from textual import on, work
from textual.app import ComposeResult
from textual.containers import Grid
from textual.message import Message
from textual.widgets import Input, Select, Static

from posedetector.app.follow_session import OTHER_PORT, port_options, protocol_of, serial_ports
from posedetector.pantilt import PROTOCOLS

PROTOCOL_CHOICES = (("Pololu Maestro", "maestro"), ("line protocol", "line"))


class PortsListed(Message, bubble=False):
    def __init__(self, ports: list[tuple[str, str]]) -> None:
        super().__init__()
        self.ports = ports


class PanTiltPortForm(Grid):
    """Port (``#port``, or a typed one in ``#port-other``) and protocol (``#protocol``) of the pan-tilt.

    A ``sim://`` port implies its protocol. The serial ports are listed in a thread when mounted and
    again on :meth:`rescan`; ``locked`` keeps the protocol as it is (while following).
    """

    def __init__(self, saved_port: str, saved_protocol: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.saved_port = saved_port
        self.saved_protocol = saved_protocol
        self.ports: list[tuple[str, str]] = []
        self.locked = False
        self._rescanning = False

    def compose(self) -> ComposeResult:
        yield Static("Port", classes="label")
        yield Select(self._options(), value=self._initial(), allow_blank=False, id="port", compact=True)
        yield Static("", classes="label", id="port-other-label")
        yield Input(
            self.saved_port if self._initial() == OTHER_PORT else "",
            placeholder="/dev/ttyUSB0, socket://...",
            id="port-other",
            compact=True,
        )
        yield Static("Protocol", classes="label")
        protocol = self.saved_protocol if self.saved_protocol in PROTOCOLS else "maestro"
        yield Select(PROTOCOL_CHOICES, value=protocol, allow_blank=False, id="protocol", compact=True)

    def on_mount(self) -> None:
        self.port_changed()
        self._list_ports()

    def _options(self) -> list[tuple[str, str]]:
        return port_options(self.ports, self.saved_port)

    def _initial(self) -> str:
        return self.saved_port if self.saved_port in [v for _, v in self._options()] else OTHER_PORT

    @property
    def chosen_port(self) -> str:
        """The port chosen or typed (stripped)."""
        value = self.query_one("#port", Select).value
        if value == OTHER_PORT:
            return self.query_one("#port-other", Input).value.strip()
        return str(value)

    @property
    def chosen_protocol(self) -> str:
        return str(self.query_one("#protocol", Select).value)

    def rescan(self) -> None:
        """List the serial ports again and say how many there are."""
        self._rescanning = True
        self._list_ports()

    @work(thread=True, exclusive=True, group="ports", exit_on_error=False, description="Listing serial ports")
    def _list_ports(self) -> None:
        try:
            ports = serial_ports()
        except Exception:  # noqa: BLE001 - listing must never break the screen: the simulators stay
            ports = []
        self.post_message(PortsListed(ports))

    def on_ports_listed(self, message: PortsListed) -> None:
        self.ports = message.ports
        select = self.query_one("#port", Select)
        current = select.value
        select.set_options(self._options())
        values = [v for _, v in self._options()]
        select.value = current if current in values else self._initial()
        self.port_changed()
        if self._rescanning:
            self._rescanning = False
            n = len(self.ports)
            found = f"{n} serial port{'s' if n != 1 else ''} found" if n else "No serial port found"
            self.notify(f"{found}: they are listed under Port, with the simulated boards.", timeout=6)

    @on(Select.Changed, "#port")
    def _port_chosen(self) -> None:
        self.port_changed()
        if self.query_one("#port", Select).value == OTHER_PORT and self.is_mounted:
            self.query_one("#port-other", Input).focus()

    @on(Input.Changed, "#port-other")
    def port_changed(self) -> None:
        """Show the typed port's field for "Other"; a ``sim://`` port sets its protocol."""
        other = self.query_one("#port", Select).value == OTHER_PORT
        self.query_one("#port-other").display = other
        self.query_one("#port-other-label").display = other
        implied = protocol_of(self.chosen_port)
        protocol = self.query_one("#protocol", Select)
        if implied in PROTOCOLS:
            protocol.value = implied
        protocol.disabled = implied is not None or self.locked
