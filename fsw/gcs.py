"""The flight software's MAVLink ground-station endpoint, ``vfa-fsw run --gcs udp:HOST:PORT`` (project
issue 13; docs/ground-station.md).

The PX4 / ArduPilot SITL convention: the flight software sends from an ephemeral UDP socket of its own
to HOST:PORT, where a ground station listens (QGroundControl and MAVProxy listen on 14550), and accepts
what the ground station sends back to that socket. This link is separate from the simulator link
(``fsw.link``, ``proto.mavlink_endpoint``): its own socket, its own key (``VFA_GCS_MAVLINK_KEY``), its
own counters. The flight software is (``VEHICLE_SYSTEM_ID``, ``FSW_COMPONENT_ID``) = (1, 1) on it too.

What goes out:

- HEARTBEAT and SYS_STATUS once per second of wall clock, from the start (also while the flight
  software waits for the simulator): type MAV_TYPE_FIXED_WING, autopilot MAV_AUTOPILOT_GENERIC,
  base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_HIL_ENABLED, custom_mode the controller
  mode's MAVLink custom mode (``proto.controller_modes``: baseline 0, rd1 1, rd2 2), system_status MAV_STATE_STANDBY
  before the first control step, ACTIVE, CRITICAL in the failsafe, POWEROFF once at the end.
- ATTITUDE and NAMED_VALUE_FLOAT ``AZ``, ``AZ_CMD`` (ft/s^2), ``ETA``, ``ETA_CMD`` (deg) every
  ``rate / GCS_TELEMETRY_RATE_HZ`` control steps (10 Hz of simulation time: deterministic in lockstep),
  time_boot_ms = simulation time, the five frames in one datagram. The sensors are pitch rate q, dihedral eta and A_z
  (``fsw.control.flight_controller.Measurement``): no pitch angle is measured, so ATTITUDE carries
  pitchspeed = q and roll = pitch = yaw = rollspeed = yawspeed = 0. ``AZ`` and ``ETA`` are the newest
  sample (held in a period without one), ``AZ_CMD`` and ``ETA_CMD`` the set-points flown.
- STATUSTEXT for every event the flight software emits (the ``vfa/fsw/event`` ones: failsafe, mode
  change, command applied, run start and end, ...), severity mapped to MAV_SEVERITY, text ``code:
  text`` in chunks of 50 characters (the STATUSTEXT ``id`` / ``chunk_seq`` fields, at most
  ``STATUSTEXT_MAX_CHUNKS``), and for every refused PARAM_SET (MAV_SEVERITY_WARNING, the reason).

What comes in: the MAVLink parameter protocol (https://mavlink.io/en/services/parameter.html; the
PARAM_* descriptions of ``proto/common.xml``) on the three parameters of ``PARAMETERS``.
PARAM_REQUEST_LIST answers every parameter (PARAM_VALUE, param_count 3, param_index); PARAM_REQUEST_READ
one (by param_index, or by param_id when the index is -1); PARAM_SET becomes a ``vfa.Command`` (origin
``gcs``) handed to the flight software's ``fsw.command_server.CommandServer.handle_command_payload``: the same
validation, queue, counters and acknowledgement (also published on ``vfa/fsw/command_ack`` when there
is a Zenoh session) as a Zenoh ``vfa/fsw/cmd`` command. Accepted: PARAM_VALUE
with the new value (the command applies at the next control step); refused: PARAM_VALUE with the
current, unchanged value and a STATUSTEXT giving the acknowledgement's reason. Current values are the
core's set-points (a read between an accepted PARAM_SET and the step that applies it still shows the
old value). An unknown parameter is counted; a PARAM_SET of one also gets a STATUSTEXT.

Acceptance, per packet, in this order (every refusal counted in ``GcsCounters``, never raised):
``malformed`` (per datagram: not MAVLink frames, bad CRC, truncated), ``unknown_message_id`` (a frame of
a message this dialect does not know), ``ignored_foreign_sysid`` (a system id other than
``GCS_SYSTEM_ID`` 255), with a key ``unsigned_dropped`` / ``bad_signature_dropped`` /
``replayed_dropped`` / ``too_many_streams_dropped`` (MAVLink 2 signing:
https://mavlink.io/en/guide/message_signing.html; a new stream is accepted when its timestamp is at most
one minute behind ours, pymavlink's and the C library's rule, then each packet must be newer than the
last of its (link id, system, component)), and requests or commands addressed to another system or
component are ``not_for_this_vehicle``.

Commands need a signed link (issue 25, item 1). Without a key the link is telemetry-only: telemetry
goes out and reads are answered, but every PARAM_SET, from any source address (loopback included),
is ``unsigned_commands_refused``: answered with PARAM_VALUE of the current, unchanged value and a
STATUSTEXT saying why (``UNSIGNED_COMMAND_REFUSAL``), never handed to the command server. With a key,
a PARAM_SET for this vehicle that is unsigned or signed with another key is answered the same way
(``KEYED_UNSIGNED_COMMAND_REFUSAL``; counted in both counters), so that a ground station without the
key shows why nothing happens; a replayed one is not answered. At most ``REFUSAL_ANSWERS_PER_S``
refusals are answered per wall second, the rest only counted (``refusals_unanswered``). Only with
``unsigned_loopback_commands`` (``vfa-fsw run --gcs-unsigned-loopback-commands``, which warns: any
process on the machine can then command) is an unsigned PARAM_SET from a loopback source accepted,
one from elsewhere being ``non_loopback_dropped`` (not answered). With a key that option changes
nothing. A ground station's key is usually made from a passphrase: ``signing_key_from_passphrase``
is the SHA-256 of it, as MAVProxy (``signing key PASSPHRASE``) and QGroundControl 4.4 / 5.x (its
"MAVLink 2 Signing" key) make it; ``vfa-sitl up`` generates one per session (``sitl.run.session``).

The control loop is never held: the socket is non-blocking, ``poll`` reads it at most every
``RECEIVE_INTERVAL_S`` and then at most ``MAX_DATAGRAMS_PER_POLL`` datagrams, sends use MSG_DONTWAIT (a
failed send is counted). Nothing here changes a number of the control loop except an accepted command,
which goes through the command queue.
"""

from __future__ import annotations

import errno
import hashlib
import math
import os
import socket
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from fsw.command_server import CommandServer
from proto import fast_mavlink, mavlink_link
from proto.channels import CHANNEL_AZ, CHANNEL_BY_NAME, CHANNEL_ETA, CHANNEL_MODE
from proto.controller_modes import UnknownControllerMode, controller_mode, mode_by_custom_mode
from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.mavlink_endpoint import (
    DONTWAIT,
    UDP_DATAGRAM_MAX_BYTES,
    DropReason,
    LinkAddress,
    LinkAddressError,
    _is_loopback,
    parse_link_address,
    verify_signature,
)

if TYPE_CHECKING:
    from fsw.core import CoreEvent, CycleResult, FlightSoftwareCore

GCS_OPTION = "--gcs"
# vfa-sitl up's default --gcs: the PX4/ArduPilot SITL convention, QGroundControl and MAVProxy listen here
DEFAULT_GCS_ADDRESS = "udp:127.0.0.1:14550"
ENV_GCS_SIGNING_KEY = "VFA_GCS_MAVLINK_KEY"
UNSIGNED_LOOPBACK_OPTION = "--gcs-unsigned-loopback-commands"
# issue 25, item 1: without a key the ground-station link is telemetry-only
UNSIGNED_WARNING = (f"warning: {GCS_OPTION}: {ENV_GCS_SIGNING_KEY} is not set: the ground-station link is "
                    f"telemetry-only, every PARAM_SET is refused (set {ENV_GCS_SIGNING_KEY}, as vfa-sitl up does, "
                    f"and the same key in the ground station; docs/ground-station.md)")
UNSIGNED_LOOPBACK_WARNING = (f"warning: {UNSIGNED_LOOPBACK_OPTION}: the ground-station link is unsigned and a "
                             "PARAM_SET from any loopback address is accepted: every process on this machine can "
                             "command the flight software through it (docs/security.md)")
UNSIGNED_LOOPBACK_IGNORED = (f"note: {UNSIGNED_LOOPBACK_OPTION} changes nothing: {ENV_GCS_SIGNING_KEY} is set, "
                             "only signed commands are accepted")
UNSIGNED_COMMAND_REFUSAL = (f"commands need a signed ground-station link: set {ENV_GCS_SIGNING_KEY} and sign "
                            "with its key (docs/ground-station.md)")
KEYED_UNSIGNED_COMMAND_REFUSAL = ("not signed with this vehicle's ground-station key (vfa-sitl up: the passphrase in "
                                  "OUT/gcs-signing.passphrase; docs/ground-station.md)")
REFUSAL_ANSWERS_PER_S = 5           # refused unsigned PARAM_SET answered (PARAM_VALUE, STATUSTEXT) per wall second
GCS_SYSTEM_ID = 255                 # the ground station's MAVLink system id (QGroundControl, MAVProxy)
GCS_SIGNING_LINK_ID = 3             # signing link id of this end (the simulator link uses 1 and 2)
COMMAND_ORIGIN = "gcs"              # vfa.Command.origin of a PARAM_SET
STATUS_INTERVAL_S = 1.0             # HEARTBEAT and SYS_STATUS, wall clock
GCS_TELEMETRY_RATE_HZ = 10.0        # ATTITUDE and NAMED_VALUE_FLOAT, simulation time
MAX_DATAGRAMS_PER_POLL = 64
RECEIVE_INTERVAL_S = 0.005          # the socket is read at most this often (a lockstep loop polls every period)
STATUSTEXT_CHARS = 50               # STATUSTEXT.text is char[50]
STATUSTEXT_MAX_CHUNKS = 6           # a longer text is cut (to 299 characters)
NEW_STREAM_TOLERANCE_TICKS = 60 * 100_000   # a new signed stream may lag our timestamp by one minute (10 us ticks)
MAX_SIGNING_STREAMS = 64            # (link id, system, component) streams remembered (the C library keeps 16)
_BASE_MODE = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
_SENSORS = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL   # q and A_z
_TARGET_ANY = 0                     # MAV_COMP_ID_ALL / broadcast system
_ATTITUDE = mavlink.MAVLink_attitude_message                  # wire order: time_boot_ms, roll ... yawspeed
_NAMED_VALUE_FLOAT = mavlink.MAVLink_named_value_float_message  # wire order: time_boot_ms, value, name
SEVERITY_BY_EVENT = {   # vfa.Severity name -> MAV_SEVERITY
    "DEBUG": mavlink.MAV_SEVERITY_DEBUG, "INFO": mavlink.MAV_SEVERITY_INFO, "NOTICE": mavlink.MAV_SEVERITY_NOTICE,
    "WARNING": mavlink.MAV_SEVERITY_WARNING, "ERROR": mavlink.MAV_SEVERITY_ERROR,
    "CRITICAL": mavlink.MAV_SEVERITY_CRITICAL,
}


@dataclass(frozen=True)
class GroundParameter:
    """One parameter of the ground station's parameter protocol: a command channel in a GCS's units."""

    name: str          # PARAM_VALUE.param_id
    channel: str       # the command channel it sets (proto.channels)
    unit: str          # what param_value is in
    description: str

    @property
    def index(self) -> int:
        return PARAMETERS.index(self)


PARAMETERS: tuple[GroundParameter, ...] = (
    GroundParameter("AZ_CMD", CHANNEL_AZ, "ft/s^2", "A_z command (deviation from trim, positive down)"),
    GroundParameter("ETA_CMD_DEG", CHANNEL_ETA, "deg", "dihedral command (absolute)"),
    GroundParameter("CTRL_MODE", CHANNEL_MODE, "", "controller mode: 0 baseline, 1 rd1, 2 rd2"),
)
PARAMETER_BY_NAME: dict[str, GroundParameter] = {parameter.name: parameter for parameter in PARAMETERS}


def parse_gcs_address(text: str) -> LinkAddress:
    """``udp:HOST:PORT`` of ``--gcs``; ``LinkAddressError`` naming ``--gcs`` and the value otherwise."""
    address = parse_link_address(text, GCS_OPTION)
    if address.scheme != "udp" or address.port == 0:
        raise LinkAddressError(f"{GCS_OPTION}: expected udp:HOST:PORT with a port 1..65535, got {text!r}")
    return address


def gcs_signing_key_from_env(environ: Mapping[str, str] | None = None) -> bytes | None:
    """The key in ``VFA_GCS_MAVLINK_KEY`` (64 hexadecimal digits), None when unset or empty;
    ``proto.mavlink_link.SigningKeyError`` naming the variable if malformed."""
    text = (os.environ if environ is None else environ).get(ENV_GCS_SIGNING_KEY, "")
    return mavlink_link.parse_signing_key(text, ENV_GCS_SIGNING_KEY) if text.strip() else None


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte MAVLink signing key a ground station makes of ``passphrase``: its SHA-256, as
    MAVProxy's signing module does (``signing key PASSPHRASE`` / ``signing setup PASSPHRASE``: the
    SHA-256 of the ASCII passphrase) and QGroundControl 4.4 / 5.x's "MAVLink 2 Signing" key setting
    (the SHA-256 of the text). ``ValueError`` naming it if it is not ASCII (MAVProxy could not
    encode it)."""
    try:
        data = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError("ground-station passphrase: expected ASCII characters only (MAVProxy's signing module "
                         "encodes it as ASCII)") from None
    return hashlib.sha256(data).digest()


def parameter_command(parameter: GroundParameter, value: float) -> vfa_pb2.Command:
    """The ``vfa.Command`` a PARAM_SET of ``parameter`` to ``value`` asks for: A_z in ft/s^2, eta in rad
    (the parameter is in deg), a mode by its name (its MAVLink custom mode, proto.controller_modes; a value
    that is no mode's is passed on as text, and the validator refuses it, naming it)."""
    if parameter.channel == CHANNEL_MODE:
        try:
            name = mode_by_custom_mode(int(value)).name if value.is_integer() else f"{value:g}"
        except UnknownControllerMode:
            name = f"{value:g}"
        return vfa_pb2.Command(channel=CHANNEL_MODE, mode=name, origin=COMMAND_ORIGIN)
    return vfa_pb2.Command(channel=parameter.channel, value=CHANNEL_BY_NAME[parameter.channel].to_wire(value),
                           origin=COMMAND_ORIGIN)


def parameter_value(parameter: GroundParameter, core: FlightSoftwareCore) -> float:
    """The current value of ``parameter``: the core's set-point flown (in the parameter's unit)."""
    if parameter.channel == CHANNEL_AZ:
        return float(core.setpoints.az_cmd)
    if parameter.channel == CHANNEL_ETA:
        return math.degrees(core.commands().eta_cmd)
    return float(controller_mode(core.controller.mode).mavlink_custom_mode)


def statustext_chunks(text: str) -> list[str]:
    """``text`` in STATUSTEXT pieces of 50 characters, at most ``STATUSTEXT_MAX_CHUNKS`` (a longer text
    is cut). A sequence of several ends with a piece shorter than 50 (its NUL marks the last chunk): an
    empty one when the text fills its last piece exactly. ASCII (anything else becomes ``?``), so that
    every piece but the last is 50 bytes whole (UTF-8 could not always be cut there)."""
    data = text.encode("ascii", "replace").decode("ascii")
    if len(data) > STATUSTEXT_CHARS:
        data = data[:STATUSTEXT_CHARS * STATUSTEXT_MAX_CHUNKS - 1]
    chunks = [data[start:start + STATUSTEXT_CHARS] for start in range(0, max(len(data), 1), STATUSTEXT_CHARS)]
    if len(chunks) > 1 and len(data) % STATUSTEXT_CHARS == 0:
        chunks.append("")
    return chunks


@dataclass
class GcsCounters:
    """What the ground-station endpoint counts over a run (the summary's ``gcs``)."""

    sent: int = 0                    # frames handed to the socket
    send_failed: int = 0             # frames the socket refused (full buffer, no route)
    datagrams: int = 0               # datagrams read from the socket
    received: int = 0                # packets accepted (ground station, signature, when keyed)
    malformed: int = 0               # datagrams with anything but whole, valid MAVLink frames
    unknown_message_id: int = 0      # frames of messages this dialect does not define
    ignored_foreign_sysid: int = 0   # packets from a system id other than 255
    unsigned_dropped: int = 0        # keyed: packets without a signature (MAVLink 1 included)
    bad_signature_dropped: int = 0   # keyed: signature not made with the key
    replayed_dropped: int = 0        # keyed: signature timestamp not newer than the stream's last (or > 1 min old)
    too_many_streams_dropped: int = 0   # keyed: a new signed stream when MAX_SIGNING_STREAMS are known
    unsigned_commands_refused: int = 0   # PARAM_SET refused for want of a signature, answered (issue 25, item 1):
    #                                      unkeyed every one; keyed those counted unsigned_ or bad_signature_dropped
    refusals_unanswered: int = 0     # of those, beyond REFUSAL_ANSWERS_PER_S in a second: not answered
    non_loopback_dropped: int = 0    # unkeyed, unsigned loopback commands on: PARAM_SET from elsewhere (unanswered)
    not_for_this_vehicle: int = 0    # requests addressed to another system or component
    unknown_parameter: int = 0       # PARAM_REQUEST_READ / PARAM_SET of a parameter not in PARAMETERS
    ignored_messages: int = 0        # accepted packets of other messages (the GCS's HEARTBEAT, ...)
    param_requests: int = 0          # PARAM_REQUEST_LIST and PARAM_REQUEST_READ answered
    params_set_accepted: int = 0
    params_set_rejected: int = 0
    statustexts: int = 0             # STATUSTEXT messages (logical ones; chunks count in ``sent``)
    port_unreachable: int = 0        # ICMP errors on the socket (nothing listens at HOST:PORT)
    handling_errors: int = 0         # datagrams whose handling failed unexpectedly (dropped; a bug if not 0)


class GcsLink:
    """The ground-station endpoint: a UDP socket, a MAVLink 2 link (signed with ``signing_key``), the
    parameter protocol and the telemetry (module docstring). Without a key it is telemetry-only (every
    PARAM_SET refused) unless ``unsigned_loopback_commands`` (then PARAM_SET from loopback is accepted;
    ignored with a key). ``attach`` gives it the flight software's core and command server; then the
    process calls ``poll`` (often: receive, 1 Hz status), ``on_cycle`` (each control step), ``event``
    (each event) and ``finish`` (at the end)."""

    def __init__(self, address: LinkAddress, signing_key: bytes | None,
                 unsigned_loopback_commands: bool = False) -> None:
        self.address, self.signing_key = address, signing_key
        self.unsigned_loopback_commands = unsigned_loopback_commands and signing_key is None
        self.counters = GcsCounters()
        info = socket.getaddrinfo(address.host, address.port, socket.AF_INET, socket.SOCK_DGRAM)  # OSError: unknown
        self.destination: tuple[str, int] = info[0][4][:2]
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.bind(("127.0.0.1", 0) if _is_loopback(self.destination[0]) else ("0.0.0.0", 0))
            self._socket.setblocking(False)
        except OSError:
            self._socket.close()
            raise
        self.link = mavlink_link.new_link(self, mavlink_link.FSW_COMPONENT_ID, signing_key, GCS_SIGNING_LINK_ID)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._next_status_s = self._next_receive_s = 0.0
        self._statustext_id = 0
        self._refusal_window_end_s, self._refusal_answers = 0.0, 0
        self._telemetry_divisor = 1
        self.core: FlightSoftwareCore | None = None
        self.command_server: CommandServer | None = None
        self.finished = False

    def attach(self, core: FlightSoftwareCore, command_server: CommandServer, rate_hz: float) -> None:
        """Serve ``core``'s set-points and hand PARAM_SET to ``command_server``; telemetry every
        ``rate_hz / GCS_TELEMETRY_RATE_HZ`` control steps."""
        self.core, self.command_server = core, command_server
        self._telemetry_divisor = max(1, round(rate_hz / GCS_TELEMETRY_RATE_HZ))

    @property
    def local_address(self) -> tuple[str, int]:
        return self._socket.getsockname()

    def describe(self) -> str:
        return f"udp:{self.destination[0]}:{self.destination[1]}"

    # -- sending -----------------------------------------------------------------------------
    def write(self, data: bytes, frames: int = 1) -> None:
        """Transport of ``self.link``: one datagram (of ``frames`` packets) to the ground station, never blocking."""
        try:
            self._socket.sendto(data, DONTWAIT, self.destination)
            self.counters.sent += frames
        except OSError:
            self.counters.send_failed += frames

    def send_status(self) -> None:
        """HEARTBEAT and SYS_STATUS now (module docstring: the state from the core's)."""
        core = self.core
        system_state = (mavlink.MAV_STATE_POWEROFF if self.finished else
                        mavlink.MAV_STATE_STANDBY if core is None or core.counters.steps == 0 else
                        mavlink.MAV_STATE_CRITICAL if core.failsafe else mavlink.MAV_STATE_ACTIVE)
        mode = 0 if core is None else controller_mode(core.controller.mode).mavlink_custom_mode
        self.link.heartbeat_send(mavlink_link.FSW_MAV_TYPE, mavlink_link.FSW_AUTOPILOT, _BASE_MODE, mode, system_state)
        healthy = core is not None and core.counters.samples_used > 0 and not core.failsafe
        self.link.sys_status_send(_SENSORS, _SENSORS, _SENSORS if healthy else 0, 0, 65_535, -1, -1, 0,
                                  min(self.counters.malformed, 65_535), 0, 0, 0, 0)

    def on_cycle(self, cycle: CycleResult, tick: int) -> None:
        """After control step number ``tick``: ATTITUDE and the NAMED_VALUE_FLOATs every
        ``rate / GCS_TELEMETRY_RATE_HZ`` steps (simulation time; the module docstring)."""
        if tick % self._telemetry_divisor or self.core is None:
            return
        time_boot_ms = (cycle.step_us // 1000) % 2**32
        commands, measurement = self.core.commands(), cycle.measurement
        values = [(_NAMED_VALUE_FLOAT, time_boot_ms, float(commands.az_cmd), b"AZ_CMD"),
                  (_NAMED_VALUE_FLOAT, time_boot_ms, math.degrees(commands.eta_cmd), b"ETA_CMD")]
        if measurement is not None:
            values[:0] = [(_ATTITUDE, time_boot_ms, 0.0, 0.0, 0.0, 0.0, float(measurement.q), 0.0),
                          (_NAMED_VALUE_FLOAT, time_boot_ms, float(measurement.az), b"AZ"),
                          (_NAMED_VALUE_FLOAT, time_boot_ms, math.degrees(measurement.eta), b"ETA")]
        self._send_packed(values)

    def _send_packed(self, messages: list[tuple[Any, ...]]) -> None:
        """(message type, field values in wire order) each, packed by ``proto.fast_mavlink.pack_frame``
        (the bytes of ``link.<message>_send``, in a fraction of pymavlink's time) and sent in one
        datagram (a MAVLink UDP datagram may hold several frames; the receiver parses it as a stream)."""
        frames = [fast_mavlink.pack_frame(self.link, kind, kind.unpacker.pack(*fields)) for kind, *fields in messages]
        self.write(b"".join(frames), len(frames))

    def event(self, event: CoreEvent) -> None:
        """STATUSTEXT of one flight-software event (``code: text``)."""
        self.statustext(SEVERITY_BY_EVENT.get(event.severity, mavlink.MAV_SEVERITY_INFO), f"{event.code}: {event.text}")

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT, in chunks of 50 characters when longer (``id`` groups them, ``chunk_seq`` orders them)."""
        chunks = statustext_chunks(text)
        message_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65_535 + 1
            message_id = self._statustext_id
        for seq, chunk in enumerate(chunks):
            self.link.statustext_send(severity, chunk.encode("ascii"), message_id, seq)
        self.counters.statustexts += 1

    def finish(self) -> None:
        """The run has ended: HEARTBEAT (and SYS_STATUS) with MAV_STATE_POWEROFF."""
        self.finished = True
        self.send_status()

    # -- receiving ---------------------------------------------------------------------------
    def poll(self, now: float | None = None) -> None:
        """Handle what the ground station sent (at most ``MAX_DATAGRAMS_PER_POLL`` datagrams, the socket
        read at most every ``RECEIVE_INTERVAL_S``) and send HEARTBEAT and SYS_STATUS when a second has
        passed (``now``: the monotonic clock, read if not given). Never blocks, never raises."""
        now = time.monotonic() if now is None else now
        if now >= self._next_status_s:
            self._next_status_s = now + STATUS_INTERVAL_S
            self.send_status()
        if now < self._next_receive_s:
            return
        self._next_receive_s = now + RECEIVE_INTERVAL_S
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, source = self._socket.recvfrom(UDP_DATAGRAM_MAX_BYTES, DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as error:   # an ICMP port unreachable from an earlier send, reported here
                if error.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    self.counters.port_unreachable += 1
                    continue
                break
            self.handle_datagram(data, source)

    def handle_datagram(self, data: bytes, source: tuple[str, int]) -> None:
        """One datagram from ``source`` (host, port): accept, count and answer its packets. Never raises."""
        self.counters.datagrams += 1
        try:
            for message in self._frames(data):
                if self._accepted(message):
                    self.counters.received += 1
                    self._dispatch(message, source)
        except Exception:   # noqa: BLE001 - a hostile datagram must never reach the control loop
            self.counters.handling_errors += 1
            self._parser = mavlink.MAVLink(None)
            self._parser.robust_parsing = True

    def _frames(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """The valid frames of one datagram; anything else in it (not frames, bad CRC, a truncated
        frame) is one ``malformed``, frames of unknown messages are ``unknown_message_id``."""
        if not data or data[0] not in (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1):
            self.counters.malformed += 1
            return []
        parser = self._parser
        try:
            messages = parser.parse_buffer(data) or []
            garbage = parser.buf_len() > 0   # a truncated frame left over
        except Exception:   # noqa: BLE001 - pymavlink raising on a hostile byte string
            messages, garbage = [], True
        finally:
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        frames = []
        for message in messages:
            if isinstance(message, mavlink.MAVLink_bad_data):
                garbage = True
            elif isinstance(message, mavlink.MAVLink_unknown):
                self.counters.unknown_message_id += 1
            else:
                frames.append(message)
        self.counters.malformed += garbage
        return frames

    def _accepted(self, message: mavlink.MAVLink_message) -> bool:
        if message.get_srcSystem() != GCS_SYSTEM_ID:
            self.counters.ignored_foreign_sysid += 1
            return False
        if self.signing_key is None:
            return True
        problem = self._signature_problem(bytes(message.get_msgbuf()))
        if problem is not None:
            setattr(self.counters, problem, getattr(self.counters, problem) + 1)
            if problem in ("unsigned_dropped", "bad_signature_dropped") and message.get_type() == "PARAM_SET" and \
                    message.target_system in (mavlink_link.VEHICLE_SYSTEM_ID, _TARGET_ANY) and \
                    message.target_component in (mavlink_link.FSW_COMPONENT_ID, _TARGET_ANY):
                # issue 25, item 1: a ground station without (the right) key is told why nothing happens
                self._refuse_unsigned_command(str(message.param_id), float(message.param_value))
            return False
        return True

    def _signature_problem(self, frame: bytes) -> str | None:
        """The counter a signed-link refusal goes to, None if the signature and its timestamp are good."""
        signature = verify_signature(self.signing_key, frame)  # type: ignore[arg-type]
        if isinstance(signature, DropReason):
            return "unsigned_dropped" if signature is DropReason.UNSIGNED else "bad_signature_dropped"
        link_id, timestamp = signature
        stream = (link_id, frame[5], frame[6])   # link id, system, component
        last = self._stream_timestamps.get(stream)
        ours = max(self.link.signing.timestamp, mavlink_link.signing_timestamp_now())
        if (last is not None and timestamp <= last) or (last is None and timestamp + NEW_STREAM_TOLERANCE_TICKS < ours):
            return "replayed_dropped"
        if last is None and len(self._stream_timestamps) >= MAX_SIGNING_STREAMS:
            return "too_many_streams_dropped"
        self._stream_timestamps[stream] = timestamp
        return None

    def _for_us(self, message: Any) -> bool:
        if message.target_system in (mavlink_link.VEHICLE_SYSTEM_ID, _TARGET_ANY) and \
                message.target_component in (mavlink_link.FSW_COMPONENT_ID, _TARGET_ANY):
            return True
        self.counters.not_for_this_vehicle += 1
        return False

    def _dispatch(self, message: Any, source: tuple[str, int]) -> None:
        kind = message.get_type()
        if kind == "PARAM_SET":
            if self.signing_key is None and not self.unsigned_loopback_commands:
                if self._for_us(message):   # issue 25, item 1: telemetry-only without a key
                    self._refuse_unsigned_command(str(message.param_id), float(message.param_value))
            elif self.signing_key is None and not _is_loopback(source[0]):
                self.counters.non_loopback_dropped += 1   # unsigned loopback commands: not from elsewhere, unanswered
            elif self._for_us(message):
                self._set_parameter(str(message.param_id), float(message.param_value))
        elif kind == "PARAM_REQUEST_LIST":
            if self._for_us(message):
                self.counters.param_requests += 1
                for parameter in PARAMETERS:
                    self.send_parameter(parameter)
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(message):
                self._read_parameter(int(message.param_index), str(message.param_id))
        else:
            self.counters.ignored_messages += 1

    def _read_parameter(self, index: int, name: str) -> None:
        """PARAM_REQUEST_READ: by ``index``, or by ``name`` when the index is -1 (negative)."""
        if index >= 0:
            parameter = PARAMETERS[index] if index < len(PARAMETERS) else None
        else:
            parameter = PARAMETER_BY_NAME.get(name)
        if parameter is None:
            self.counters.unknown_parameter += 1
            return
        self.counters.param_requests += 1
        self.send_parameter(parameter)

    def send_parameter(self, parameter: GroundParameter, value: float | None = None) -> None:
        """PARAM_VALUE of ``parameter`` (``value`` None: the current one)."""
        if value is None:
            value = parameter_value(parameter, self.core) if self.core is not None else math.nan
        self.link.param_value_send(parameter.name.encode("ascii"), value, mavlink.MAV_PARAM_TYPE_REAL32,
                                   len(PARAMETERS), parameter.index)

    def _refuse_unsigned_command(self, name: str, value: float) -> None:
        """A PARAM_SET without a valid signature (any on a telemetry-only link; unsigned or signed with
        another key on a keyed one): PARAM_VALUE of the unchanged value (a known parameter) and a
        STATUSTEXT saying why, at most ``REFUSAL_ANSWERS_PER_S`` a second (the rest counted, not
        answered); the command server never sees it (issue 25, item 1)."""
        self.counters.unsigned_commands_refused += 1
        now = time.monotonic()
        if now >= self._refusal_window_end_s:
            self._refusal_window_end_s, self._refusal_answers = now + 1.0, 0
        if self._refusal_answers >= REFUSAL_ANSWERS_PER_S:
            self.counters.refusals_unanswered += 1
            return
        self._refusal_answers += 1
        reason = UNSIGNED_COMMAND_REFUSAL if self.signing_key is None else KEYED_UNSIGNED_COMMAND_REFUSAL
        parameter = PARAMETER_BY_NAME.get(name)
        if parameter is not None:
            self.send_parameter(parameter)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET {name} {value:g} refused: {reason}")

    def _set_parameter(self, name: str, value: float) -> None:
        """PARAM_SET ``name`` = ``value`` through the command server (the module docstring)."""
        parameter = PARAMETER_BY_NAME.get(name)
        if parameter is None:
            self.counters.unknown_parameter += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET {name}: unknown parameter (known: "
                            f"{', '.join(PARAMETER_BY_NAME)})")
            return
        if self.command_server is None:
            return
        ack = self.command_server.handle_command_payload(parameter_command(parameter, value).SerializeToString())
        self.command_server.publish_ack(ack)
        if ack.accepted:
            self.counters.params_set_accepted += 1
            self.send_parameter(parameter, value)
            return
        self.counters.params_set_rejected += 1
        self.send_parameter(parameter)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET {name} {value:g} rejected: {ack.reason}")

    # -- the end -----------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The counters, the addresses and who may command (the end-of-run summary's ``gcs``)."""
        return {"address": self.describe(), "local_address": "{}:{}".format(*self.local_address),
                "signing": self.signing_key is not None, "commands": self.command_acceptance,
                **asdict(self.counters)}

    @property
    def command_acceptance(self) -> str:
        """Which PARAM_SET are accepted: ``signed``, ``unsigned_loopback`` or ``none`` (telemetry-only)."""
        if self.signing_key is not None:
            return "signed"
        return "unsigned_loopback" if self.unsigned_loopback_commands else "none"

    def close(self) -> None:
        self._socket.close()
