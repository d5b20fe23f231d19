"""Hardening of the MAVLink link (project issue 10, "MAVLink"; docs/sitl-processes.md, "Signing and
liveness" and "Link acceptance"; docs/sitl-contracts.md section 1).

- signing is on by default: the key from ``VFA_MAVLINK_KEY`` or ``VFA_MAVLINK_KEY_FILE``, none
  without ``--insecure`` is refused;
- signature timestamps follow the wall clock, and a stream whose first frame was signed before the
  receiver started is ``replayed`` (no replay across restarts);
- one datagram, one count: ``rx_datagrams == rx_packets + sum(dropped)`` for one-frame datagrams;
- the UDP source lock (client: its server only; unsigned server: its first peer), TCP unsigned: the
  first connection keeps the link;
- unsigned, one packet cannot end (POWEROFF), reconfigure (VFA_SIM_CONFIG) or abort (non-finite
  controls) a run.

Sockets are on 127.0.0.1 only, ephemeral ports, bounded counts and waits.
"""

from __future__ import annotations

import math
import os
import random
import secrets
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from fsw.link import FswLink
from fsw.process import add_run_arguments
from fsw.run_config import RunConfigError, RunOptions
from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.lockstep import DEFAULT_PEER_TIMEOUT_S
from proto.mavlink_endpoint import DropReason, LinkAddress, MavlinkEndpoint
from proto.mavlink_link import (
    ENV_SIGNING_KEY,
    ENV_SIGNING_KEY_FILE,
    FSW_COMPONENT_ID,
    FSW_SIGNING_LINK_ID,
    SIMULATOR_COMPONENT_ID,
    SIMULATOR_SIGNING_LINK_ID,
    SigningKeyError,
    signing_key_for_run,
    signing_key_from_env,
    signing_timestamp_now,
)
from proto.scenario import load_scenario
from simulator.core import ServeOptions
from simulator.serve import SimulatorProcess
from sitl.bench.attack_frames import FOREIGN_SYSTEM_ID, FrameCapture, frame_sender, heartbeat_frame

WAIT_S = 5.0
PERIOD_US = 10_000


def _heartbeats(component_id: int, key: bytes | None, link_id: int, count: int = 1,
                system_id: int = mavlink_link.VEHICLE_SYSTEM_ID) -> list[bytes]:
    """``count`` HEARTBEATs of one sender (``sitl.bench.attack_frames``), one stream: the timestamps count up."""
    link, capture = frame_sender(component_id, key, link_id, system_id)
    return [heartbeat_frame(link, capture) for _ in range(count)]


def _timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def _server(key: bytes | None, scheme: str = "udp") -> MavlinkEndpoint:
    return MavlinkEndpoint(LinkAddress(scheme, "127.0.0.1", 0), serve=True, own_component_id=SIMULATOR_COMPONENT_ID,
                           peer_component_id=FSW_COMPONENT_ID, signing_key=key,
                           signing_link_id=SIMULATOR_SIGNING_LINK_ID)


def _client(server: MavlinkEndpoint, key: bytes | None, scheme: str = "udp") -> MavlinkEndpoint:
    port = server.local_address[1]
    return MavlinkEndpoint(LinkAddress(scheme, "127.0.0.1", port), serve=False, own_component_id=FSW_COMPONENT_ID,
                           peer_component_id=SIMULATOR_COMPONENT_ID, signing_key=key,
                           signing_link_id=FSW_SIGNING_LINK_ID, bind=("127.0.0.1", 0))


def _send_heartbeat(endpoint: MavlinkEndpoint) -> None:
    endpoint.link.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                 mavlink.MAV_STATE_ACTIVE)


def _poll_until(endpoint: MavlinkEndpoint, done, timeout_s: float = WAIT_S) -> list:
    """Poll ``endpoint`` until ``done()`` or the timeout; the accepted messages."""
    accepted: list = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done():
        accepted.extend(endpoint.poll(0.02))
    accepted.extend(endpoint.poll(0.0))
    return accepted


# -- signing key --------------------------------------------------------------------------------

def test_the_key_comes_from_the_variable_or_from_a_file(tmp_path: Path) -> None:
    key = secrets.token_bytes(32)
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(key.hex() + "\n")
    assert signing_key_from_env({ENV_SIGNING_KEY: key.hex()}) == key
    assert signing_key_from_env({ENV_SIGNING_KEY_FILE: str(key_file)}) == key
    assert signing_key_from_env({ENV_SIGNING_KEY: "", ENV_SIGNING_KEY_FILE: ""}) is None


def test_a_bad_key_file_or_both_variables_are_refused_naming_them(tmp_path: Path) -> None:
    missing = tmp_path / "missing.key"
    malformed = tmp_path / "malformed.key"
    malformed.write_text("zz" * 32)
    short = tmp_path / "short.key"
    short.write_text("abcd")
    binary = tmp_path / "binary.key"
    binary.write_bytes(b"\xff\xfe" * 32)
    for path in (missing, malformed, short, binary):
        with pytest.raises(SigningKeyError) as error:
            signing_key_from_env({ENV_SIGNING_KEY_FILE: str(path)})
        assert ENV_SIGNING_KEY_FILE in str(error.value) and str(path) in str(error.value)
    with pytest.raises(SigningKeyError, match=f"{ENV_SIGNING_KEY} and {ENV_SIGNING_KEY_FILE}"):
        signing_key_from_env({ENV_SIGNING_KEY: "ab" * 32, ENV_SIGNING_KEY_FILE: str(malformed)})


def test_signing_is_required_unless_insecure() -> None:
    with pytest.raises(SigningKeyError) as error:
        signing_key_for_run(insecure=False, environ={})
    assert ENV_SIGNING_KEY in str(error.value) and "--insecure" in str(error.value)
    assert signing_key_for_run(insecure=True, environ={}) is None
    assert signing_key_for_run(insecure=False, environ={ENV_SIGNING_KEY: "ab" * 32}) == b"\xab" * 32
    assert signing_key_for_run(insecure=True, environ={ENV_SIGNING_KEY: "ab" * 32}) == b"\xab" * 32


def test_peer_timeout_flag_and_its_deprecated_alias() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_run_arguments(parser)
    base = ["--gains", "g.json", "--link", "udp:127.0.0.1:9"]
    assert parser.parse_args(base).peer_timeout == DEFAULT_PEER_TIMEOUT_S
    assert parser.parse_args([*base, "--peer-timeout", "1.5"]).peer_timeout == 1.5
    assert parser.parse_args([*base, "--link-timeout", "3"]).peer_timeout == 3.0
    assert parser.parse_args(base).insecure is False


# -- signature timestamps and replay ------------------------------------------------------------

def test_outgoing_signature_timestamps_follow_the_wall_clock() -> None:
    """pymavlink adds 1 per packet to the timestamp of configure time: 20 packets and 50 ms later it
    lagged the wall clock by ~5000 ticks."""
    key = secrets.token_bytes(32)
    link, capture = frame_sender(FSW_COMPONENT_ID, key, FSW_SIGNING_LINK_ID)
    frames = [heartbeat_frame(link, capture) for _ in range(20)]
    time.sleep(0.05)
    before = signing_timestamp_now()
    frames.append(heartbeat_frame(link, capture))
    timestamps = [_timestamp(frame) for frame in frames]
    assert all(later > earlier for earlier, later in zip(timestamps, timestamps[1:], strict=False))
    assert timestamps[-1] >= before
    # a burst faster than 10 us per packet still counts up by one
    burst = _heartbeats(FSW_COMPONENT_ID, key, FSW_SIGNING_LINK_ID, count=200)
    assert len({_timestamp(frame) for frame in burst}) == 200


def test_frames_signed_before_the_receiver_started_are_replayed_and_fresh_ones_accepted() -> None:
    """No replay across restarts: a recorded stream, re-sent to a receiver that started after it was
    signed, is refused (the old rule accepted anything less than a minute old)."""
    key = secrets.token_bytes(32)
    recorded = _heartbeats(FSW_COMPONENT_ID, key, FSW_SIGNING_LINK_ID, count=3)
    time.sleep(0.02)
    server = _server(key)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as replayer:
        for frame in recorded:
            replayer.sendto(frame, server.local_address)
        _poll_until(server, lambda: server.counters.rx_datagrams >= len(recorded))
        assert server.counters.dropped[DropReason.REPLAYED] == len(recorded)
        assert server.counters.rx_packets == 0
        fresh = _heartbeats(FSW_COMPONENT_ID, key, FSW_SIGNING_LINK_ID, count=2)
        for frame in fresh:
            replayer.sendto(frame, server.local_address)
        accepted = _poll_until(server, lambda: server.counters.rx_datagrams >= len(recorded) + 2)
        assert len(accepted) == 2 and server.counters.rx_packets == 2
        # the stream's own frames again: not newer than the last accepted one
        replayer.sendto(fresh[0], server.local_address)
        _poll_until(server, lambda: server.counters.rx_datagrams >= len(recorded) + 3)
        assert server.counters.dropped[DropReason.REPLAYED] == len(recorded) + 1
    server.close()


def test_a_live_signed_pair_talks_and_a_restarted_client_is_followed() -> None:
    key = secrets.token_bytes(32)
    server = _server(key)
    client = _client(server, key)
    try:
        _send_heartbeat(client)
        assert _poll_until(server, lambda: server.counters.rx_packets >= 1)
        _send_heartbeat(server)
        assert _poll_until(client, lambda: client.counters.rx_packets >= 1)
        for _ in range(50):   # a busy stream: the timestamps stay ahead of every earlier one
            _send_heartbeat(client)
        _poll_until(server, lambda: server.counters.rx_packets >= 51)
        assert server.counters.rx_packets == 51 and sum(server.counters.dropped.values()) == 0
        restarted = _client(server, key)   # a restarted flight software: new port, same key and stream
        try:
            _send_heartbeat(restarted)
            _poll_until(server, lambda: server.counters.rx_packets >= 52)
            assert server.counters.rx_packets == 52
            _send_heartbeat(server)   # signed: the server follows the newest authenticated source
            assert _poll_until(restarted, lambda: restarted.counters.rx_packets >= 1)
        finally:
            restarted.close()
    finally:
        client.close()
        server.close()


# -- counting datagrams -------------------------------------------------------------------------

def test_every_datagram_is_counted_once_whatever_it_holds() -> None:
    """A mix of valid, unsigned, badly signed, foreign, truncated, corrupted and random datagrams on a
    real socket: ``rx_datagrams == rx_packets + sum(dropped)`` and each garbage datagram is one
    ``malformed`` (pymavlink cuts random bytes into several fragments; each used to count)."""
    key = secrets.token_bytes(32)
    server = _server(key)
    rng = random.Random(10)
    # one stream each (link ids 20..24): shuffled, frames of one stream would arrive out of order
    valid = [_heartbeats(FSW_COMPONENT_ID, key, 20 + i)[0] for i in range(5)]
    corrupted = bytearray(valid[0])
    corrupted[12] ^= 0xFF
    version_1 = FrameCapture()   # a MAVLink 1 frame: sitl.bench.attack_frames builds MAVLink 2 only
    mavlink.MAVLink(version_1, srcSystem=1, srcComponent=FSW_COMPONENT_ID).heartbeat_send(
        mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, force_mavlink1=True)
    garbage = [b"", b"\x00" * 20 + b"not mavlink", valid[1][: len(valid[1]) // 2], bytes(corrupted),
               version_1.frames[0],
               b"\xfd" + rng.randbytes(300), valid[2][:8] + rng.randbytes(40),
               *(rng.randbytes(rng.randint(1, 600)) for _ in range(20))]
    expected = {
        DropReason.UNSIGNED: _heartbeats(FSW_COMPONENT_ID, None, FSW_SIGNING_LINK_ID, count=2),
        DropReason.BAD_SIGNATURE: _heartbeats(FSW_COMPONENT_ID, secrets.token_bytes(32), FSW_SIGNING_LINK_ID, 2),
        DropReason.FOREIGN: [*_heartbeats(SIMULATOR_COMPONENT_ID, key, 7),
                             *_heartbeats(FSW_COMPONENT_ID, key, 8, system_id=FOREIGN_SYSTEM_ID)],
    }
    datagrams = [*valid, *garbage, *(d for group in expected.values() for d in group)]
    rng.shuffle(datagrams)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            for datagram in datagrams:
                sender.sendto(datagram, server.local_address)
                time.sleep(0.0005)
            _poll_until(server, lambda: server.counters.rx_datagrams >= len(datagrams))
        counters = server.counters
        assert counters.rx_datagrams == len(datagrams)
        assert counters.rx_datagrams == counters.rx_packets + sum(counters.dropped.values())
        assert counters.rx_packets == len(valid)
        assert counters.dropped[DropReason.MALFORMED] == len(garbage)
        for reason, group in expected.items():
            assert counters.dropped[reason] == len(group), reason
        assert counters.dropped[DropReason.REPLAYED] == 0
        assert counters.to_dict()["rx_datagrams"] == len(datagrams)
    finally:
        server.close()


# -- the source lock ----------------------------------------------------------------------------

def test_the_client_accepts_datagrams_from_its_server_only() -> None:
    for key in (None, secrets.token_bytes(32)):
        server = _server(key)
        client = _client(server, key)
        try:
            _send_heartbeat(client)
            assert _poll_until(server, lambda s=server: s.counters.rx_packets >= 1)
            forged = _heartbeats(SIMULATOR_COMPONENT_ID, key, SIMULATOR_SIGNING_LINK_ID, count=3)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                for frame in forged:
                    attacker.sendto(frame, client.local_address)
            _poll_until(client, lambda c=client: c.counters.rx_datagrams >= 3)
            assert client.counters.rx_packets == 0 and client.counters.dropped[DropReason.FOREIGN] == 3
            _send_heartbeat(server)
            assert _poll_until(client, lambda c=client: c.counters.rx_packets >= 1)
        finally:
            client.close()
            server.close()


def test_an_unsigned_server_keeps_answering_its_first_peer() -> None:
    """Unsigned, a datagram from another address neither reaches the simulator's logic nor redirects
    its answers (fake controls cannot steer the plant)."""
    server = _server(None)
    client = _client(server, None)
    try:
        _send_heartbeat(client)
        assert _poll_until(server, lambda: server.counters.rx_packets >= 1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", 0))
            attacker.settimeout(0.3)
            # finite, out-of-range controls (not sitl.bench.attack_frames' NaN ones): the lock stops steering,
            # not only NaN
            controls = mavlink_link.actuator_controls(9.0, 9.0, 9.0, 9.0, 9e9)
            link, capture = frame_sender(FSW_COMPONENT_ID, None, 0)
            link.hil_actuator_controls_send(0, controls, 0, 0)
            for frame in (*_heartbeats(FSW_COMPONENT_ID, None, 0, count=2), capture.take()):
                attacker.sendto(frame, server.local_address)
            accepted = _poll_until(server, lambda: server.counters.rx_datagrams >= 4)
            assert accepted == [] and server.counters.dropped[DropReason.FOREIGN] == 3
            _send_heartbeat(server)
            assert _poll_until(client, lambda: client.counters.rx_packets >= 1)
            with pytest.raises(TimeoutError):
                attacker.recvfrom(65_535)
    finally:
        client.close()
        server.close()


def test_an_unsigned_tcp_server_refuses_a_second_connection() -> None:
    server = _server(None, "tcp")
    client = _client(server, None, "tcp")
    try:
        _poll_until(client, lambda: client.has_peer)
        _send_heartbeat(client)
        assert _poll_until(server, lambda: server.counters.rx_packets >= 1)
        with socket.create_connection(server.local_address, timeout=2.0) as intruder:
            _poll_until(server, lambda: server.counters.dropped[DropReason.FOREIGN] >= 1)
            intruder.settimeout(2.0)
            assert intruder.recv(16) == b""   # closed at once
        assert server.connections == 1
        _send_heartbeat(client)
        assert _poll_until(server, lambda: server.counters.rx_packets >= 2)
    finally:
        client.close()
        server.close()


# -- the flight software's link: POWEROFF and VFA_SIM_CONFIG ------------------------------------

# decoded messages, not sitl.bench.attack_frames' wire frames: FswLink.receive takes what the endpoint accepted
def _config(period_us: int = PERIOD_US, lockstep: bool = True, scenario: str = "demo"):
    return mavlink.MAVLink_vfa_sim_config_message(period_us, 0.0, int(lockstep), scenario.encode())


def _poweroff():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_POWEROFF, 3)


def _fsw_link(key: bytes | None) -> tuple[FswLink, MavlinkEndpoint, list]:
    address = LinkAddress("udp", "127.0.0.1", 9)   # never sent to in these tests
    endpoint = MavlinkEndpoint(address, serve=False, own_component_id=FSW_COMPONENT_ID,
                               peer_component_id=SIMULATOR_COMPONENT_ID, signing_key=key,
                               signing_link_id=FSW_SIGNING_LINK_ID, bind=("127.0.0.1", 0))
    events: list = []
    link = FswLink(endpoint, RunOptions(link=address), PERIOD_US, lambda *step: None,
                   lambda *event: events.append(event))
    return link, endpoint, events


def test_unsigned_one_packet_cannot_end_or_reconfigure_the_flight_software() -> None:
    link, endpoint, events = _fsw_link(None)
    try:
        link.receive(_config())
        adopted = link.sim_config
        link.receive(_poweroff())
        assert not link.poweroff_heard and link.counters.poweroff_ignored == 1 and link.last_was_poweroff
        link.receive(_config(period_us=20_000, lockstep=False, scenario="spoofed"))   # used to exit 2
        link.receive(_config(period_us=5_000))
        assert link.sim_config == adopted and link.lockstep is True
        assert link.counters.config_changes_ignored == 2
        assert [code for _, code, _ in events] == ["link.connected", "link.config_change_ignored"]
        link.receive(mavlink.MAVLink_vfa_sensors_message(0, 0, 0.0, 0.17, 0.0, mavlink.VFA_SENSOR_FLAGS_LOCKSTEP))
        assert not link.last_was_poweroff   # genuine traffic after a POWEROFF: not the end
    finally:
        endpoint.close()


def test_signed_the_simulators_poweroff_ends_and_a_first_mismatched_config_is_refused() -> None:
    link, endpoint, _ = _fsw_link(secrets.token_bytes(32))
    try:
        with pytest.raises(RunConfigError, match="--rate"):
            link.receive(_config(period_us=20_000))
        link.receive(_config())
        link.receive(_poweroff())
        assert link.poweroff_heard and link.counters.poweroff_ignored == 0
    finally:
        endpoint.close()


# -- the simulator: non-finite controls ---------------------------------------------------------

def _simulator(tmp_path: Path, lockstep: bool) -> SimulatorProcess:
    path = tmp_path / "nan.toml"
    path.write_text(textwrap.dedent("""
        [scenario]
        name = "nan"
        duration_s = 0.1
        [trim]
        eta_deg = 10.0
        [simulation]
        control_rate_hz = 100.0
    """))
    endpoint = _server(None)
    return SimulatorProcess(load_scenario(path), ServeOptions(link=LinkAddress("udp", "127.0.0.1", 0),
                                                              lockstep=lockstep), endpoint, None)


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_non_finite_controls_are_refused_and_the_plant_holds_the_last_good_command(tmp_path: Path,
                                                                                   lockstep: bool) -> None:
    """It used to abort the run ("non-finite actuator command from the flight software")."""
    process = _simulator(tmp_path, lockstep)
    try:
        held = process.plant.last_command
        pending = process._sample(0)
        for bad in (math.nan, math.inf, -math.inf):   # decoded messages (_handle_answer), not wire frames
            controls = mavlink_link.actuator_controls(held[0], bad, held[2], held[3], held[4])
            process._handle_answer(mavlink.MAVLink_hil_actuator_controls_message(0, controls, 0, 0), pending)
        assert process.counters.non_finite_controls == 3 and process.counters.answers == 0
        assert pending.answered   # the pending sample counts as answered: lockstep neither stalls nor aborts
        command = pending.controls if lockstep else process._newest_controls
        assert command == held
        assert process._advance(command)
        assert all(math.isfinite(value) for value in process.plant.state)
        good = mavlink_link.actuator_controls(*held)
        process.sim_time_us = PERIOD_US
        pending = process._sample(1)
        process._handle_answer(mavlink.MAVLink_hil_actuator_controls_message(PERIOD_US, good, 0, 0), pending)
        assert process.counters.answers == 1 and process.counters.non_finite_controls == 3
    finally:
        process.endpoint.close()


# -- the command lines: signing on by default ---------------------------------------------------

def _run_cli(argv: list[str], env: dict[str, str] | None = None,
             timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k not in (ENV_SIGNING_KEY, ENV_SIGNING_KEY_FILE)}
    environment.update(env or {})
    return subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, env=environment,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)


@pytest.mark.sitl
def test_both_processes_refuse_to_start_unsigned_without_insecure(tmp_path: Path,
                                                                  small_gain_table_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('[scenario]\nname = "s"\nduration_s = 1.0\n[trim]\neta_deg = 10.0\n')
    commands = {"vfa-sim serve": ["simulator.cli", "serve", "--scenario", str(scenario), "--link", "udp:127.0.0.1:0"],
                "vfa-fsw run": ["fsw.cli", "run", "--gains", str(small_gain_table_path), "--link",
                                "udp:127.0.0.1:9"]}
    for tool, argv in commands.items():
        result = _run_cli(argv)
        assert result.returncode == 2, (tool, result.stderr)
        assert result.stderr.startswith(f"{tool}: error: ")
        assert ENV_SIGNING_KEY in result.stderr and "--insecure" in result.stderr, result.stderr
        missing = tmp_path / "no-such.key"
        result = _run_cli(argv, {ENV_SIGNING_KEY_FILE: str(missing)})
        assert result.returncode == 2 and ENV_SIGNING_KEY_FILE in result.stderr and str(missing) in result.stderr


@pytest.mark.sitl
def test_insecure_warns_in_one_line_that_the_link_is_unsigned(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('[scenario]\nname = "s"\nduration_s = 1.0\n[trim]\neta_deg = 10.0\n')
    result = _run_cli(["simulator.cli", "serve", "--scenario", str(scenario), "--link", "udp:127.0.0.1:0",
                       "--insecure", "--connect-timeout", "0.3", "--zenoh-listen", "", "--zenoh-connect", ""])
    lines = [line for line in result.stderr.splitlines() if "unsigned" in line]
    assert len(lines) == 1 and lines[0].startswith("vfa-sim serve: warning: --insecure"), result.stderr
    # no Zenoh credentials either: that is said too, in its own line
    assert "vfa-sim serve: warning: --insecure: the Zenoh session is unauthenticated" in result.stderr, result.stderr
    assert result.returncode == 1, result.stderr   # then: no flight software within --connect-timeout
