"""The flight software's ground-station endpoint, ``fsw.gcs`` (project issue 13; docs/ground-station.md).

Unit tests on one ``GcsLink`` with a real core and command server and real loopback sockets: the
``Ground`` below is the ground station (a UDP socket the link sends to, a MAVLink 2 encoder as system
255). Datagrams reach the link through ``GcsLink.handle_datagram`` with a source address of the test's
choosing (a non-loopback one included), or through its socket and ``poll``. Also: the simulator link
never accepts system 255, and ``vfa-fsw run`` refuses a bad ``--gcs`` or ``VFA_GCS_MAVLINK_KEY``.

Issue 25, item 1: without a key the link is telemetry-only (every PARAM_SET refused with the reason);
unsigned commands from loopback only with ``--gcs-unsigned-loopback-commands`` (the ``loopback_commands``
fixture), which warns; a key made of a passphrase the way MAVProxy makes it; and the session's
ground-station key of ``vfa-sitl up`` (``sitl.run.session.SitlSession``, no router started).
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import random
import secrets
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fsw.command_server import CommandServer
from fsw.control.flight_controller import ControllerConfig, Measurement
from fsw.core import CoreEvent, FlightSoftwareCore
from fsw.gcs import (
    COMMAND_ORIGIN,
    ENV_GCS_SIGNING_KEY,
    GCS_SYSTEM_ID,
    KEYED_UNSIGNED_COMMAND_REFUSAL,
    MAX_DATAGRAMS_PER_POLL,
    MAX_SIGNING_STREAMS,
    PARAMETER_BY_NAME,
    PARAMETERS,
    RECEIVE_INTERVAL_S,
    REFUSAL_ANSWERS_PER_S,
    STATUSTEXT_CHARS,
    UNSIGNED_COMMAND_REFUSAL,
    UNSIGNED_LOOPBACK_IGNORED,
    UNSIGNED_LOOPBACK_WARNING,
    UNSIGNED_WARNING,
    GcsLink,
    gcs_signing_key_from_env,
    parameter_command,
    parse_gcs_address,
    signing_key_from_passphrase,
    statustext_chunks,
)
from fsw.process import add_run_arguments, run_command
from proto import mavlink_link
from proto.controller_modes import CONTROLLER_MODE_REGISTRY, CONTROLLER_MODES
from proto.generated import vfa_mavlink as mavlink
from proto.mavlink_endpoint import LinkAddress, LinkAddressError, LinkCounters, MavlinkEndpoint, PacketFilter

LOOPBACK = ("127.0.0.1", 14550)
ELSEWHERE = ("192.0.2.7", 14550)     # TEST-NET-1: a non-loopback source (never contacted)
KEY = secrets.token_bytes(32)
WAIT_S = 0.1   # the link has sent before a test reads: its datagrams are queued on loopback already
_UNKNOWN_CUSTOM_MODE = 1 + max(m.mavlink_custom_mode for m in CONTROLLER_MODE_REGISTRY)   # one past the registry's
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def _float32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


class Ground:
    """A ground station for the tests: its socket (the GcsLink's destination), an encoder sending as
    (``system_id``, 190), signed with ``key`` if given, and a decoder checking our signatures with it."""

    def __init__(self, key: bytes | None = None, system_id: int = 255) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.encoder = mavlink_link.WallClockSigningMAVLink(None, srcSystem=system_id, srcComponent=190)
        if key is not None:
            mavlink_link.configure_signing(self.encoder, key, 0)
        self.decoder = mavlink.MAVLink(None)
        self.decoder.robust_parsing = True
        if key is not None:
            self.decoder.signing.secret_key = key

    @property
    def address(self) -> LinkAddress:
        return LinkAddress("udp", "127.0.0.1", self.socket.getsockname()[1])

    def pack(self, message: mavlink.MAVLink_message) -> bytes:
        return bytes(message.pack(self.encoder))

    def received(self, wait_s: float = WAIT_S) -> list[Any]:
        """Every message the link sent until ``wait_s`` passes without one."""
        messages = []
        self.socket.settimeout(wait_s)
        while True:
            try:
                data = self.socket.recv(65_535)
            except TimeoutError:
                break
            for message in self.decoder.parse_buffer(data) or []:
                assert not isinstance(message, mavlink.MAVLink_bad_data), message
                assert (message.get_srcSystem(), message.get_srcComponent()) == (1, 1)
                messages.append(message)
        return messages

    def close(self) -> None:
        self.socket.close()


@pytest.fixture
def core(small_points) -> FlightSoftwareCore:
    return FlightSoftwareCore(small_points, ControllerConfig(rate_hz=100.0, mode="rd2"), 5, 0.0, math.radians(10.0))


@pytest.fixture
def server(core) -> Iterator[CommandServer]:
    with CommandServer(None, next_step_sim_time_us=lambda: 0, limits=core.limits) as command_server:
        yield command_server


def _pair(core: FlightSoftwareCore, server: CommandServer, key: bytes | None = None,
          ground_key: bytes | None = None, system_id: int = 255,
          loopback_commands: bool = False) -> tuple[GcsLink, Ground]:
    ground = Ground(ground_key if ground_key is not None else key, system_id)
    link = GcsLink(ground.address, key, unsigned_loopback_commands=loopback_commands)
    link.attach(core, server, 100.0)
    return link, ground


@pytest.fixture
def unkeyed(core, server) -> Iterator[tuple[GcsLink, Ground]]:
    """No key: the telemetry-only link (issue 25, item 1)."""
    link, ground = _pair(core, server)
    yield link, ground
    link.close()
    ground.close()


@pytest.fixture
def loopback_commands(core, server) -> Iterator[tuple[GcsLink, Ground]]:
    """No key, ``--gcs-unsigned-loopback-commands``: unsigned PARAM_SET from loopback accepted."""
    link, ground = _pair(core, server, loopback_commands=True)
    yield link, ground
    link.close()
    ground.close()


def _param_set(ground: Ground, name: str, value: float, target: tuple[int, int] = (1, 1)) -> bytes:
    return ground.pack(ground.encoder.param_set_encode(*target, name.encode(), value, REAL32))


def _of_type(messages: list[Any], kind: str) -> list[Any]:
    return [message for message in messages if message.get_type() == kind]


def _statustexts(messages: list[Any]) -> list[tuple[int, str]]:
    """(severity, text) of each logical STATUSTEXT, chunks (same id) joined in chunk_seq order."""
    texts: list[tuple[int, str]] = []
    chunks: dict[int, list[Any]] = {}
    for message in _of_type(messages, "STATUSTEXT"):
        if message.id == 0:
            texts.append((message.severity, message.text))
            continue
        chunks.setdefault(message.id, []).append(message)
        if len(message.text) < STATUSTEXT_CHARS:   # the NUL: the last chunk
            parts = sorted(chunks.pop(message.id), key=lambda chunk: chunk.chunk_seq)
            texts.append((message.severity, "".join(chunk.text for chunk in parts)))
    return texts


# -- the parameter table ---------------------------------------------------------------------------

def test_the_parameter_table_names_three_real32_parameters_on_the_command_channels() -> None:
    assert [(p.name, p.channel, p.unit, p.index) for p in PARAMETERS] == [
        ("AZ_CMD", "az", "ft/s^2", 0), ("ETA_CMD_DEG", "eta", "deg", 1), ("CTRL_MODE", "mode", "", 2)]
    assert all(len(p.name) <= 16 for p in PARAMETERS)   # PARAM_VALUE.param_id is char[16]
    az = parameter_command(PARAMETER_BY_NAME["AZ_CMD"], -1.0)
    assert (az.channel, az.value, az.origin, az.apply_at_sim_time_us) == ("az", -1.0, COMMAND_ORIGIN, 0)
    eta = parameter_command(PARAMETER_BY_NAME["ETA_CMD_DEG"], 10.5)
    assert eta.channel == "eta" and eta.value == pytest.approx(math.radians(10.5), abs=0.0)
    # the registry's custom modes map to their names; anything else is passed on as text, for the validator to refuse
    assert [parameter_command(PARAMETER_BY_NAME["CTRL_MODE"], v).mode for v in (0.0, 1.0, 2.0)] == [
        "baseline", "rd1", "rd2"]
    for mode in CONTROLLER_MODE_REGISTRY:
        assert parameter_command(PARAMETER_BY_NAME["CTRL_MODE"], float(mode.mavlink_custom_mode)).mode == mode.name
    assert [parameter_command(PARAMETER_BY_NAME["CTRL_MODE"], v).mode for v in (1.5, float(_UNKNOWN_CUSTOM_MODE),
                                                                               -1.0)] == [
        "1.5", str(_UNKNOWN_CUSTOM_MODE), "-1"]
    assert not parameter_command(PARAMETER_BY_NAME["CTRL_MODE"], 1.0).HasField("value")


def test_param_request_list_answers_every_parameter_with_its_count_and_index(unkeyed) -> None:
    link, ground = unkeyed
    link.handle_datagram(ground.pack(ground.encoder.param_request_list_encode(1, 0)), LOOPBACK)
    values = _of_type(ground.received(), "PARAM_VALUE")
    assert [(v.param_id, v.param_index, v.param_count, v.param_type) for v in values] == [
        ("AZ_CMD", 0, 3, REAL32), ("ETA_CMD_DEG", 1, 3, REAL32), ("CTRL_MODE", 2, 3, REAL32)]
    assert [v.param_value for v in values] == [0.0, _float32(10.0), 2.0]
    assert link.counters.param_requests == 1 and link.counters.received == 1


def test_param_request_read_by_id_or_index_and_an_unknown_one_unanswered(unkeyed) -> None:
    link, ground = unkeyed
    encoder = ground.encoder
    for request in (encoder.param_request_read_encode(1, 1, b"CTRL_MODE", -1),
                    encoder.param_request_read_encode(1, 1, b"", 0),
                    encoder.param_request_read_encode(1, 1, b"NO_SUCH", -1),
                    encoder.param_request_read_encode(1, 1, b"", 7)):
        link.handle_datagram(ground.pack(request), ELSEWHERE)   # reading is not commanding: any source
    values = _of_type(ground.received(), "PARAM_VALUE")
    assert [(v.param_id, v.param_value, v.param_index) for v in values] == [("CTRL_MODE", 2.0, 2), ("AZ_CMD", 0.0, 0)]
    assert link.counters.unknown_parameter == 2 and link.counters.param_requests == 2


# -- PARAM_SET --------------------------------------------------------------------------------------

def test_an_accepted_param_set_is_a_queued_command_answered_with_the_new_value(loopback_commands, core,
                                                                             server) -> None:
    link, ground = loopback_commands
    link.handle_datagram(_param_set(ground, "AZ_CMD", -1.0), LOOPBACK)
    link.handle_datagram(_param_set(ground, "ETA_CMD_DEG", 10.5), LOOPBACK)
    link.handle_datagram(_param_set(ground, "CTRL_MODE", 1.0, target=(0, 0)), LOOPBACK)   # broadcast target
    values = _of_type(ground.received(), "PARAM_VALUE")
    assert [(v.param_id, v.param_value) for v in values] == [("AZ_CMD", -1.0), ("ETA_CMD_DEG", 10.5),
                                                             ("CTRL_MODE", 1.0)]
    assert link.counters.params_set_accepted == 3 and server.accepted_count == 3
    due = server.take_due(0)
    assert [(c.channel, c.value, c.origin) for c in due] == [("az", -1.0, "gcs"), ("eta", math.radians(10.5), "gcs"),
                                                           ("mode", "rd1", "gcs")]
    # the set-points change at the control step that applies the commands (what a read answers then)
    cycle = core.cycle(0, Measurement(0.0, math.radians(10.0), 0.0), due)
    assert [e.code for e in cycle.events] == ["command.applied"] * 2 + ["mode.change", "command.applied"]
    link.handle_datagram(ground.pack(ground.encoder.param_request_list_encode(1, 1)), LOOPBACK)
    assert [v.param_value for v in _of_type(ground.received(), "PARAM_VALUE")] == [-1.0, 10.5, 1.0]


@pytest.mark.parametrize(("name", "value", "reason"), [
    ("AZ_CMD", 7.0, "value: A_z command 7 ft/s^2 outside [-2.5, 2.5] ft/s^2"),
    ("AZ_CMD", math.nan, "value: A_z command nan is not a finite number"),
    ("ETA_CMD_DEG", 20.0, "value: eta command 0.349066 rad (20 deg) outside [9, 11] deg"),
    ("CTRL_MODE", 1.5, f"mode: unknown controller mode '1.5' (expected one of {', '.join(CONTROLLER_MODES)})"),
    ("CTRL_MODE", float(_UNKNOWN_CUSTOM_MODE), f"mode: unknown controller mode '{_UNKNOWN_CUSTOM_MODE}' "
                                                f"(expected one of {', '.join(CONTROLLER_MODES)})"),
])
def test_a_rejected_param_set_answers_the_unchanged_value_and_the_reason(loopback_commands, server, name, value,
                                                                         reason) -> None:
    link, ground = loopback_commands
    link.handle_datagram(_param_set(ground, name, value), LOOPBACK)
    messages = ground.received()
    [answer] = _of_type(messages, "PARAM_VALUE")
    assert answer.param_id == name
    assert answer.param_value == {"AZ_CMD": 0.0, "ETA_CMD_DEG": _float32(10.0), "CTRL_MODE": 2.0}[name]
    [(severity, text)] = _statustexts(messages)
    assert severity == mavlink.MAV_SEVERITY_WARNING
    assert text == f"PARAM_SET {name} {value:g} rejected: {reason}"
    assert link.counters.params_set_rejected == 1 and server.rejected_count == 1 and server.pending_count == 0


def test_a_param_set_of_an_unknown_parameter_is_counted_and_explained(loopback_commands, server) -> None:
    link, ground = loopback_commands
    link.handle_datagram(_param_set(ground, "THR_MAX", 1.0), LOOPBACK)
    messages = ground.received()
    assert not _of_type(messages, "PARAM_VALUE")
    assert _statustexts(messages) == [(mavlink.MAV_SEVERITY_WARNING, "PARAM_SET THR_MAX: unknown parameter "
                                                                     "(known: AZ_CMD, ETA_CMD_DEG, CTRL_MODE)")]
    assert link.counters.unknown_parameter == 1 and server.accepted_count + server.rejected_count == 0


# -- who is accepted --------------------------------------------------------------------------------

@pytest.mark.parametrize("system_id", [1, 42, 254])
def test_packets_from_another_system_id_are_ignored_and_counted(core, server, system_id) -> None:
    link, ground = _pair(core, server, system_id=system_id)
    try:
        link.handle_datagram(_param_set(ground, "AZ_CMD", -1.0), LOOPBACK)
        link.handle_datagram(ground.pack(ground.encoder.param_request_list_encode(1, 1)), LOOPBACK)
        assert ground.received() == []
        assert link.counters.ignored_foreign_sysid == 2 and link.counters.received == 0
        assert server.pending_count == 0
    finally:
        link.close()
        ground.close()


def test_requests_addressed_to_another_vehicle_are_ignored(unkeyed, server) -> None:
    link, ground = unkeyed
    link.handle_datagram(_param_set(ground, "AZ_CMD", -1.0, target=(2, 1)), LOOPBACK)
    link.handle_datagram(_param_set(ground, "AZ_CMD", -1.0, target=(1, 100)), LOOPBACK)
    link.handle_datagram(ground.pack(ground.encoder.param_request_list_encode(3, 0)), LOOPBACK)
    assert ground.received() == []
    assert link.counters.not_for_this_vehicle == 3 and server.pending_count == 0


def test_unsigned_loopback_commands_a_param_set_from_outside_loopback_is_dropped_unanswered(loopback_commands,
                                                                                           server) -> None:
    link, ground = loopback_commands
    link.handle_datagram(_param_set(ground, "AZ_CMD", -1.0), ELSEWHERE)
    link.handle_datagram(_param_set(ground, "AZ_CMD", 7.0), ELSEWHERE)
    assert ground.received() == []
    assert link.counters.non_loopback_dropped == 2 and server.accepted_count + server.rejected_count == 0
    link.handle_datagram(_param_set(ground, "AZ_CMD", -1.0), ("127.0.0.5", 40000))   # all of 127/8 is loopback
    assert [v.param_value for v in _of_type(ground.received(), "PARAM_VALUE")] == [-1.0]


def test_without_a_key_every_param_set_is_refused_with_a_statustext_saying_why(unkeyed, core, server) -> None:
    """Issue 25, item 1: the reproduction (an unsigned PARAM_SET from a local socket switched CTRL_MODE to
    baseline and set AZ_CMD -0.5) is refused from loopback and from anywhere else, answered with the
    unchanged value and the reason, and never reaches the command server."""
    link, ground = unkeyed
    link.handle_datagram(_param_set(ground, "CTRL_MODE", 0.0), LOOPBACK)
    link.handle_datagram(_param_set(ground, "AZ_CMD", -0.5), ("127.0.0.5", 40000))
    link.handle_datagram(_param_set(ground, "ETA_CMD_DEG", 10.5), ELSEWHERE)
    link.handle_datagram(_param_set(ground, "THR_MAX", 1.0), LOOPBACK)
    messages = ground.received()
    assert [(v.param_id, v.param_value) for v in _of_type(messages, "PARAM_VALUE")] == [
        ("CTRL_MODE", 2.0), ("AZ_CMD", 0.0), ("ETA_CMD_DEG", _float32(10.0))]   # unchanged: rd2, 0, 10 deg
    assert _statustexts(messages) == [(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET {name} refused: "
                                                                     f"{UNSIGNED_COMMAND_REFUSAL}")
                                      for name in ("CTRL_MODE 0", "AZ_CMD -0.5", "ETA_CMD_DEG 10.5", "THR_MAX 1")]
    assert "set VFA_GCS_MAVLINK_KEY" in UNSIGNED_COMMAND_REFUSAL
    assert link.counters.unsigned_commands_refused == 4 and link.counters.received == 4
    assert link.counters.params_set_accepted == link.counters.params_set_rejected == 0
    assert server.accepted_count + server.rejected_count == 0 and server.pending_count == 0
    assert core.controller.mode == "rd2" and core.setpoints.az_cmd == 0.0
    summary = link.summary()
    assert (summary["signing"], summary["commands"], summary["unsigned_commands_refused"]) == (False, "none", 4)
    # reads still work: the link is telemetry and parameter reads
    link.handle_datagram(ground.pack(ground.encoder.param_request_list_encode(1, 1)), LOOPBACK)
    assert len(_of_type(ground.received(), "PARAM_VALUE")) == 3


def test_refusals_are_answered_at_most_a_few_a_second(unkeyed, server) -> None:
    link, ground = unkeyed
    flood = b"".join(_param_set(ground, "AZ_CMD", -1.0) for _ in range(200))   # one datagram, 200 frames
    link.handle_datagram(flood, LOOPBACK)
    messages = ground.received()
    assert len(_of_type(messages, "PARAM_VALUE")) == len(_statustexts(messages)) == REFUSAL_ANSWERS_PER_S
    assert link.counters.unsigned_commands_refused == 200
    assert link.counters.refusals_unanswered == 200 - REFUSAL_ANSWERS_PER_S
    assert link.counters.handling_errors == 0 and server.pending_count == 0


def test_with_unsigned_loopback_commands_and_a_key_only_signed_commands_count(core, server) -> None:
    link, ground = _pair(core, server, key=KEY, loopback_commands=True)
    unsigned = Ground()
    try:
        assert not link.unsigned_loopback_commands and link.summary()["commands"] == "signed"
        link.handle_datagram(_param_set(unsigned, "AZ_CMD", -1.0), LOOPBACK)
        assert link.counters.unsigned_dropped == 1 and server.pending_count == 0
    finally:
        for end in (link, ground, unsigned):
            end.close()


def test_a_key_made_from_a_passphrase_as_mavproxy_makes_it_accepts_its_signed_param_set(core, server) -> None:
    """MAVProxy's ``signing key PASSPHRASE`` (and QGroundControl 4.4 / 5.x's signing key): the key is the
    SHA-256 of the passphrase; a ground station signing like pymavlink's ``mavutil.setup_signing``
    (link id 0, timestamp now) commands the link keyed with ``signing_key_from_passphrase``."""
    assert signing_key_from_passphrase("abc").hex() == (
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")   # FIPS 180-2's SHA-256 of "abc"
    with pytest.raises(ValueError, match="ASCII"):
        signing_key_from_passphrase("pass\u00e9")
    passphrase = secrets.token_hex(16)
    mavproxy_key = hashlib.sha256(passphrase.encode("ascii")).digest()   # MAVProxy's passphrase_to_key
    link = GcsLink(LinkAddress("udp", "127.0.0.1", 9), signing_key_from_passphrase(passphrase))
    ground = Ground()
    link.attach(core, server, 100.0)
    link.destination = ground.socket.getsockname()
    try:
        sender = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=190)
        sender.signing.secret_key, sender.signing.sign_outgoing, sender.signing.link_id = mavproxy_key, True, 0
        sender.signing.timestamp = int((time.time() - 1420070400) * 100_000)   # 10 us since 2015, as mavutil
        link.handle_datagram(bytes(sender.param_set_encode(1, 1, b"AZ_CMD", -0.5, REAL32).pack(sender)), ELSEWHERE)
        ground.decoder.signing.secret_key = mavproxy_key
        [answer] = _of_type(ground.received(), "PARAM_VALUE")
        assert (answer.param_id, answer.param_value) == ("AZ_CMD", -0.5) and answer.get_signed()
        assert link.counters.params_set_accepted == 1 and [c.value for c in server.take_due(0)] == [-0.5]
    finally:
        link.close()
        ground.close()


def test_unkeyed_mavlink_1_packets_are_accepted(unkeyed) -> None:
    link, ground = unkeyed
    v1 = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    link.handle_datagram(bytes(v1.param_request_list_encode(1, 1).pack(v1, force_mavlink1=True)), LOOPBACK)
    assert len(_of_type(ground.received(), "PARAM_VALUE")) == 3 and link.counters.received == 1


def test_keyed_only_packets_signed_with_the_key_are_accepted_from_anywhere(core, server) -> None:
    link, ground = _pair(core, server, key=KEY)
    stranger = Ground(secrets.token_bytes(32))
    unsigned = Ground()
    try:
        signed = _param_set(ground, "AZ_CMD", -1.0)
        link.handle_datagram(_param_set(unsigned, "AZ_CMD", -2.0), LOOPBACK)
        link.handle_datagram(_param_set(stranger, "AZ_CMD", -2.0), LOOPBACK)
        v1 = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        link.handle_datagram(bytes(v1.param_set_encode(1, 1, b"AZ_CMD", -2.0, REAL32).pack(v1, force_mavlink1=True)),
                             LOOPBACK)
        assert link.counters.unsigned_dropped == 2 and link.counters.bad_signature_dropped == 1
        link.handle_datagram(signed, ELSEWHERE)   # signed: no loopback rule
        link.handle_datagram(signed, ELSEWHERE)   # the same packet again: a replay
        assert link.counters.replayed_dropped == 1
        old = Ground(KEY)
        old.encoder.signing.timestamp = mavlink_link.signing_timestamp_now() - 2 * 60 * 100_000   # 2 minutes ago
        old.encoder.signing.link_id = 9
        link.handle_datagram(_param_set(old, "AZ_CMD", -2.0), LOOPBACK)
        assert link.counters.replayed_dropped == 2
        old.close()
        messages = ground.received()   # our packets verify with the key (Ground's decoder checks them)
        # the unsigned, the wrongly signed and the MAVLink 1 PARAM_SET are answered with the unchanged value
        # and the reason (issue 25, item 1); the replays are not answered
        assert [(v.param_id, v.param_value) for v in _of_type(messages, "PARAM_VALUE")] == [
            ("AZ_CMD", 0.0)] * 3 + [("AZ_CMD", -1.0)]
        assert _statustexts(messages) == [(mavlink.MAV_SEVERITY_WARNING,
                                           f"PARAM_SET AZ_CMD -2 refused: {KEYED_UNSIGNED_COMMAND_REFUSAL}")] * 3
        assert link.counters.unsigned_commands_refused == 3
        assert ground.decoder.signing.goodsig_count == len(messages) and ground.decoder.signing.badsig_count == 0
        assert [c.value for c in server.take_due(0)] == [-1.0]
        assert link.counters.params_set_accepted == 1 and link.counters.received == 1
    finally:
        for end in (link, ground, stranger, unsigned):
            end.close()


def test_keyed_at_most_max_signing_streams_are_remembered(core, server) -> None:
    link, ground = _pair(core, server, key=KEY)
    try:
        for link_id in range(MAX_SIGNING_STREAMS + 1):
            ground.encoder.signing.link_id = link_id
            link.handle_datagram(ground.pack(ground.encoder.heartbeat_encode(6, 8, 0, 0, 4)), LOOPBACK)
        assert link.counters.received == MAX_SIGNING_STREAMS and link.counters.too_many_streams_dropped == 1
    finally:
        link.close()
        ground.close()


def test_malformed_datagrams_are_counted_and_never_raise(loopback_commands, server) -> None:
    link, ground = loopback_commands
    good = _param_set(ground, "AZ_CMD", -1.0)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    for data in (b"", b"hello", good[:-3], bytes(bad_crc), good + b"\x00garbage"):
        link.handle_datagram(data, LOOPBACK)
    assert link.counters.malformed == 5
    assert link.counters.params_set_accepted == 1   # the whole frame before the garbage
    unknown = bytearray(good)
    unknown[7:10] = (0x99, 0x99, 0x00)   # message id 39321: no such message in the dialect
    link.handle_datagram(bytes(unknown), LOOPBACK)
    assert link.counters.unknown_message_id == 1
    generator = random.Random(13)
    for _ in range(500):
        data = bytearray(good) if generator.random() < 0.5 else bytearray(generator.randbytes(generator.randint(1, 80)))
        for _ in range(generator.randint(1, 4)):
            data[generator.randrange(len(data))] = generator.randrange(256)
        link.handle_datagram(bytes(data), LOOPBACK)
    assert link.counters.datagrams == 506 and link.counters.handling_errors == 0


def test_a_poll_reads_a_bounded_number_of_datagrams_and_never_blocks(unkeyed) -> None:
    link, ground = unkeyed
    request = ground.pack(ground.encoder.heartbeat_encode(6, 8, 0, 0, 4))   # a GCS heartbeat: accepted, ignored
    for _ in range(MAX_DATAGRAMS_PER_POLL + 36):
        ground.socket.sendto(request, link.local_address)
    time.sleep(0.1)
    now = time.monotonic()
    link.poll(now)
    assert time.monotonic() - now < 0.1
    assert link.counters.datagrams == MAX_DATAGRAMS_PER_POLL
    link.poll(now + 0.5 * RECEIVE_INTERVAL_S)   # the socket is read at most every RECEIVE_INTERVAL_S
    assert link.counters.datagrams == MAX_DATAGRAMS_PER_POLL
    link.poll(now + RECEIVE_INTERVAL_S)
    assert link.counters.datagrams == MAX_DATAGRAMS_PER_POLL + 36 == link.counters.ignored_messages
    link.poll(now + 2 * RECEIVE_INTERVAL_S)   # nothing queued: returns at once
    assert link.counters.datagrams == MAX_DATAGRAMS_PER_POLL + 36


def test_nobody_listening_at_the_ground_station_address_is_no_error(core, server) -> None:
    ground = Ground()
    link = GcsLink(ground.address, None)
    ground.close()   # the port is closed now: ICMP port unreachable
    link.attach(core, server, 100.0)
    try:
        for _ in range(3):
            link.send_status()
            link.poll()
        assert link.counters.sent + link.counters.send_failed == 8   # 3 + the first poll's, 2 packets each
    finally:
        link.close()


# -- what goes out ----------------------------------------------------------------------------------

def test_the_heartbeat_says_fixed_wing_generic_custom_mode_and_the_state(unkeyed, core, server) -> None:
    link, ground = unkeyed
    link.poll()
    link.poll()   # within the second: no second heartbeat
    messages = ground.received()
    [heartbeat] = _of_type(messages, "HEARTBEAT")
    assert (heartbeat.type, heartbeat.autopilot) == (mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC)
    assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert (heartbeat.custom_mode, heartbeat.system_status) == (2, mavlink.MAV_STATE_STANDBY)   # rd2, not flying
    [sys_status] = _of_type(messages, "SYS_STATUS")
    assert sys_status.onboard_control_sensors_health == 0

    def state() -> tuple[int, int, int]:
        link.send_status()
        [beat] = _of_type(ground.received(), "HEARTBEAT")
        return beat.custom_mode, beat.system_status, beat.base_mode

    sample = Measurement(0.0, math.radians(10.0), 0.0)
    core.cycle(0, sample)
    assert state()[:2] == (2, mavlink.MAV_STATE_ACTIVE)
    server.handle_command_payload(parameter_command(PARAMETER_BY_NAME["CTRL_MODE"], 0.0).SerializeToString())
    core.cycle(10_000, sample, server.take_due(10_000))
    assert state()[:2] == (0, mavlink.MAV_STATE_ACTIVE)   # baseline
    for k in range(2, 10):
        core.cycle(k * 10_000, None)
    assert core.failsafe and state()[:2] == (0, mavlink.MAV_STATE_CRITICAL)
    link.finish()
    [last] = _of_type(ground.received(), "HEARTBEAT")
    assert last.system_status == mavlink.MAV_STATE_POWEROFF


def test_attitude_and_named_values_at_10_hz_of_simulation_time(unkeyed, core) -> None:
    link, ground = unkeyed
    for tick in range(30):
        measurement = Measurement(0.01 * tick, math.radians(10.0 + 0.01 * tick), -0.1 * tick)
        link.on_cycle(core.cycle(tick * 10_000, measurement), tick)
    messages = ground.received()
    attitudes = _of_type(messages, "ATTITUDE")
    assert [a.time_boot_ms for a in attitudes] == [0, 100, 200]   # every 10th step at 100 Hz
    assert [a.pitchspeed for a in attitudes] == [0.0, _float32(0.1), _float32(0.2)]
    assert all(a.pitch == a.roll == a.yaw == a.rollspeed == a.yawspeed == 0.0 for a in attitudes)
    named = [(n.time_boot_ms, n.name, n.value) for n in _of_type(messages, "NAMED_VALUE_FLOAT")]
    assert [name for t, name, _ in named if t == 100] == ["AZ", "ETA", "AZ_CMD", "ETA_CMD"]
    values = {name: value for t, name, value in named if t == 200}
    assert values == pytest.approx({"AZ": -2.0, "ETA": 10.2, "AZ_CMD": 0.0, "ETA_CMD": 10.0}, rel=1e-6)


def test_the_telemetry_frames_are_the_bytes_pymavlink_packs_in_one_datagram(unkeyed, core) -> None:
    link, ground = unkeyed
    cycle = core.cycle(120_000, Measurement(0.0123, math.radians(10.4), -0.75))
    reference = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    reference.seq = link.link.seq
    link.on_cycle(cycle, 0)
    ground.socket.settimeout(WAIT_S)
    datagram = ground.socket.recv(65_535)
    measurement = cycle.measurement
    expected = [reference.attitude_encode(120, 0.0, 0.0, 0.0, 0.0, measurement.q, 0.0),
                reference.named_value_float_encode(120, b"AZ", measurement.az),
                reference.named_value_float_encode(120, b"ETA", math.degrees(measurement.eta)),
                reference.named_value_float_encode(120, b"AZ_CMD", 0.0),
                reference.named_value_float_encode(120, b"ETA_CMD", 10.0)]
    frames = []
    for message in expected:   # as reference.send would: pack, then the next sequence number
        frames.append(bytes(message.pack(reference)))
        reference.seq = (reference.seq + 1) % 256
    assert datagram == b"".join(frames)
    assert link.counters.sent == 5


def test_events_become_statustext_with_their_severity_in_chunks_of_50(unkeyed) -> None:
    link, ground = unkeyed
    link.event(CoreEvent("NOTICE", "mode.change", "controller mode rd2 -> rd1", 0))
    long_text = "no sensor sample for 5 control periods (50 ms): trim surfaces, adaptation frozen"
    link.event(CoreEvent("WARNING", "failsafe.enter", long_text, 10_000))
    link.event(CoreEvent("INFO", "run.end", "x" * (2 * STATUSTEXT_CHARS - len("run.end: ")), 20_000))
    messages = ground.received()
    assert _statustexts(messages) == [(mavlink.MAV_SEVERITY_NOTICE, "mode.change: controller mode rd2 -> rd1"),
                                      (mavlink.MAV_SEVERITY_WARNING, f"failsafe.enter: {long_text}"),
                                      (mavlink.MAV_SEVERITY_INFO, "run.end: " + "x" * 91)]
    chunks = _of_type(messages, "STATUSTEXT")
    assert [(c.id, c.chunk_seq) for c in chunks] == [(0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2)]
    assert chunks[-1].text == ""   # 100 characters: an empty chunk ends the sequence
    assert statustext_chunks("y" * 1000) == ["y" * STATUSTEXT_CHARS] * 5 + ["y" * 49]   # cut, still terminated
    assert statustext_chunks("z" * STATUSTEXT_CHARS) == ["z" * STATUSTEXT_CHARS]   # one chunk: id 0, no NUL needed
    assert statustext_chunks("\u00e9" * 60) == ["?" * STATUSTEXT_CHARS, "?" * 10]   # ASCII: whole 50-byte pieces


# -- configuration ----------------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["udp:127.0.0.1", "tcp:127.0.0.1:14550", "udp:127.0.0.1:0", "udp:127.0.0.1:x",
                                  "127.0.0.1:14550", "udp:127.0.0.1:70000"])
def test_a_bad_gcs_address_names_the_option_and_the_value(text: str) -> None:
    with pytest.raises(LinkAddressError, match="--gcs") as raised:
        parse_gcs_address(text)
    assert repr(text) in str(raised.value)
    assert parse_gcs_address("udp:127.0.0.1:14550") == LinkAddress("udp", "127.0.0.1", 14550)


def test_the_gcs_key_comes_from_its_own_variable() -> None:
    assert gcs_signing_key_from_env({}) is None and gcs_signing_key_from_env({ENV_GCS_SIGNING_KEY: " "}) is None
    assert gcs_signing_key_from_env({ENV_GCS_SIGNING_KEY: KEY.hex()}) == KEY
    with pytest.raises(mavlink_link.SigningKeyError, match=ENV_GCS_SIGNING_KEY):
        gcs_signing_key_from_env({ENV_GCS_SIGNING_KEY: "abc"})


def _run_args(gains: Path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_run_arguments(parser)
    return parser.parse_args(["--gains", str(gains), "--link", "udp:127.0.0.1:9", "--insecure", *extra])


@pytest.mark.parametrize("value", ["udp:127.0.0.1", "tcp:127.0.0.1:14550", "udp:127.0.0.1:0"])
def test_vfa_fsw_run_refuses_a_bad_gcs_value_with_exit_2(small_gain_table_path, capsys, value) -> None:
    assert run_command(_run_args(small_gain_table_path, "--gcs", value)) == 2
    error = capsys.readouterr().err
    assert error.startswith("vfa-fsw run: error: --gcs: ") and repr(value) in error


def test_vfa_fsw_run_refuses_unsigned_loopback_commands_without_gcs(small_gain_table_path, capsys) -> None:
    assert run_command(_run_args(small_gain_table_path, "--gcs-unsigned-loopback-commands")) == 2
    assert capsys.readouterr().err == ("vfa-fsw run: error: --gcs-unsigned-loopback-commands: needs --gcs "
                                       "udp:HOST:PORT\n")


@pytest.mark.parametrize(("key", "flag", "notice", "acceptance"), [
    (False, False, UNSIGNED_WARNING, "none"),
    (False, True, UNSIGNED_LOOPBACK_WARNING, "unsigned_loopback"),
    (True, True, UNSIGNED_LOOPBACK_IGNORED, "signed"),
    (True, False, None, "signed"),
])
def test_vfa_fsw_run_says_who_can_command_through_the_ground_station_link(
        small_gain_table_path, capsys, monkeypatch, key, flag, notice, acceptance) -> None:
    """The notice on stderr and the link ``vfa-fsw run`` builds; the run itself is stubbed (it stops
    where the flight-software process would start), the Zenoh session too."""
    import fsw.flight_software
    import proto.zenoh_session

    links: list[GcsLink] = []

    def stop_before_the_run(*_args: Any, gcs: GcsLink, **_kwargs: Any) -> None:
        links.append(gcs)
        raise ValueError("stub: stopped before the run")

    class NoSession:
        def close(self) -> None:
            pass

    monkeypatch.setattr(fsw.flight_software, "FlightSoftwareProcess", stop_before_the_run)
    monkeypatch.setattr(proto.zenoh_session, "open_session", lambda settings: NoSession())
    if key:
        monkeypatch.setenv(ENV_GCS_SIGNING_KEY, KEY.hex())
    else:
        monkeypatch.delenv(ENV_GCS_SIGNING_KEY, raising=False)
    extra = ["--gcs-unsigned-loopback-commands"] if flag else []
    assert run_command(_run_args(small_gain_table_path, "--gcs", "udp:127.0.0.1:14550", *extra)) == 2
    error = capsys.readouterr().err
    notices = [line for line in error.splitlines() if "--gcs" in line and "stub" not in line]
    assert notices == ([] if notice is None else [f"vfa-fsw run: {notice}"])
    [link] = links
    assert link.command_acceptance == acceptance and link.unsigned_loopback_commands == (flag and not key)


def test_vfa_fsw_run_refuses_a_malformed_gcs_key_with_exit_2(small_gain_table_path, capsys, monkeypatch) -> None:
    monkeypatch.setenv(ENV_GCS_SIGNING_KEY, "not-a-key")
    assert run_command(_run_args(small_gain_table_path, "--gcs", "udp:127.0.0.1:14550")) == 2
    assert f"vfa-fsw run: error: {ENV_GCS_SIGNING_KEY}: expected 64 hexadecimal digits" in capsys.readouterr().err


# -- the simulator link never takes the ground station's packets --------------------------------------

def test_the_simulator_link_filter_drops_system_255() -> None:
    for peer, own in ((mavlink_link.SIMULATOR_COMPONENT_ID, mavlink_link.FSW_COMPONENT_ID),
                      (mavlink_link.FSW_COMPONENT_ID, mavlink_link.SIMULATOR_COMPONENT_ID)):
        for key in (None, KEY):
            counters = LinkCounters()
            packet_filter = PacketFilter(peer, key, counters)
            for component in (peer, own, 190):
                sender = mavlink_link.WallClockSigningMAVLink(None, srcSystem=255, srcComponent=component)
                if key is not None:
                    mavlink_link.configure_signing(sender, key, 0)
                message = sender.param_set_encode(1, 1, b"AZ_CMD", -1.0, REAL32)
                frame = bytes(message.pack(sender))
                [parsed] = mavlink.MAVLink(None).parse_buffer(frame)
                assert not packet_filter.accept(parsed)
            assert counters.dropped["foreign"] == 3 and counters.rx_packets == 0


def test_the_simulator_endpoint_drops_a_datagram_from_system_255() -> None:
    simulator = MavlinkEndpoint(LinkAddress("udp", "127.0.0.1", 0), serve=True,
                                own_component_id=mavlink_link.SIMULATOR_COMPONENT_ID,
                                peer_component_id=mavlink_link.FSW_COMPONENT_ID, signing_key=None,
                                signing_link_id=mavlink_link.SIMULATOR_SIGNING_LINK_ID)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ground = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink_link.FSW_COMPONENT_ID)
        sender.sendto(bytes(ground.heartbeat_encode(6, 8, 0, 0, 4).pack(ground)), simulator.local_address)
        deadline = time.monotonic() + WAIT_S
        while simulator.counters.rx_datagrams == 0 and time.monotonic() < deadline:
            assert simulator.poll(0.05) == []
        assert simulator.counters.dropped["foreign"] == 1 and simulator.counters.rx_packets == 0
        assert not simulator.has_peer   # the unsigned server did not lock onto the ground station
    finally:
        sender.close()
        simulator.close()


# -- the session's ground-station key (vfa-sitl up; issue 25, item 1) ----------------------------------

def _roles_with_gcs_key(session: Any) -> dict[str, str]:
    from proto.zenoh_access import AccessRole

    return {role.value: env[ENV_GCS_SIGNING_KEY] for role in AccessRole
            if ENV_GCS_SIGNING_KEY in (env := session.environment(role))}


def test_a_session_makes_the_ground_station_key_of_a_fresh_passphrase_and_writes_it_0600(tmp_path, monkeypatch):
    from sitl.run.session import SitlSession

    monkeypatch.delenv(ENV_GCS_SIGNING_KEY, raising=False)
    session = SitlSession(tmp_path, gcs_signing=True)
    other = SitlSession(tmp_path, gcs_signing=True)
    passphrase = session.gcs_passphrase
    assert passphrase is not None and len(passphrase) == 32 and passphrase != other.gcs_passphrase
    key_hex = hashlib.sha256(passphrase.encode("ascii")).hexdigest()   # what MAVProxy makes of the passphrase
    assert _roles_with_gcs_key(session) == {"fsw": key_hex}            # the flight software only
    path = session.write_gcs_signing(tmp_path)
    script = tmp_path / "gcs-signing.mavproxy"
    assert path == tmp_path / "gcs-signing.passphrase" and path.read_text() == passphrase + "\n"
    assert os.stat(path).st_mode & 0o777 == 0o600 and os.stat(script).st_mode & 0o777 == 0o600
    assert script.read_text().splitlines()[-1] == f"@signing key {passphrase}"   # MAVProxy's script syntax
    lines = session.gcs_instructions("udp:127.0.0.1:14550")
    assert all(passphrase not in line for line in lines)   # printed lines name the files, never the passphrase
    assert f"`mavproxy.py --master=udpin:127.0.0.1:14550 --cmd='script {script}'`" in lines[0]
    assert str(path) in lines[1] and "QGroundControl" in lines[1]
    assert session.describe_gcs() == {"gcs_signing": True, "gcs_key_given": False, "gcs_passphrase_file": str(path),
                                      "gcs_mavproxy_script": str(script)}
    assert session.remove_gcs_signing() == [path.name, script.name] and not path.exists() and not script.exists()


def test_a_session_uses_a_given_ground_station_key_and_removes_stale_passphrase_files(tmp_path, monkeypatch):
    from sitl.run.session import SitlSession

    given = secrets.token_hex(32)
    monkeypatch.setenv(ENV_GCS_SIGNING_KEY, given)
    (tmp_path / "gcs-signing.passphrase").write_text("of an earlier session\n")
    (tmp_path / "gcs-signing.mavproxy").write_text("@signing key of-an-earlier-session\n")
    session = SitlSession(tmp_path, gcs_signing=True)
    assert session.gcs_key_given and session.gcs_passphrase is None
    assert _roles_with_gcs_key(session) == {"fsw": given}
    assert session.write_gcs_signing(tmp_path) is None and not any(tmp_path.glob("gcs-signing.*"))
    assert "signed with the VFA_GCS_MAVLINK_KEY given" in session.gcs_instructions("udp:127.0.0.1:14550")[0]
    monkeypatch.setenv(ENV_GCS_SIGNING_KEY, "abc")
    with pytest.raises(mavlink_link.SigningKeyError, match=ENV_GCS_SIGNING_KEY):
        SitlSession(tmp_path, gcs_signing=True)


def test_a_session_without_ground_station_signing_removes_an_inherited_key(tmp_path, monkeypatch):
    from sitl.run.session import SitlSession

    inherited = secrets.token_hex(32)
    monkeypatch.setenv(ENV_GCS_SIGNING_KEY, inherited)
    for session in (SitlSession(tmp_path, gcs_signing=False), SitlSession(tmp_path, insecure=True, gcs_signing=True)):
        assert session.gcs_signing_key_hex is None and _roles_with_gcs_key(session) == {}
        why = "--insecure" if session.insecure else "--gcs-unsigned-loopback"
        [line] = session.gcs_instructions("udp:127.0.0.1:14550")
        assert line.startswith("warning: ") and f"unsigned ({why})" in line
        assert line.endswith("MAVProxy: `mavproxy.py --master=udpin:127.0.0.1:14550`")
    # not the session's business (ProcessPair, the tests): the variable passes on as before
    assert set(_roles_with_gcs_key(SitlSession(tmp_path)).values()) == {inherited}
