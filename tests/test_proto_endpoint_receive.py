"""Receiving on a UDP ``MavlinkEndpoint`` (issue 11, item 2; ``proto.mavlink_endpoint`` docstring,
"Waiting"): the lockstep wait (one blocking ``recvfrom`` bounded by SO_RCVTIMEO) and the fast
framing of VFA_SENSORS / HIL_ACTUATOR_CONTROLS (``proto.fast_mavlink``) accept and refuse exactly
what the ``select`` wait and pymavlink's framing do, with the same counters. Real loopback sockets;
every wait is bounded; no timing is asserted beyond "returns"."""

from __future__ import annotations

import secrets
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest

from proto import fast_mavlink
from proto.generated import vfa_mavlink as mavlink
from proto.lockstep import MAX_POLL_S
from proto.mavlink_endpoint import BLOCKING_RECEIVE_MIN_S, LinkAddress, MavlinkEndpoint
from proto.mavlink_link import (
    FSW_COMPONENT_ID,
    FSW_SIGNING_LINK_ID,
    SIMULATOR_COMPONENT_ID,
    SIMULATOR_SIGNING_LINK_ID,
    new_link,
)
from sitl.bench.attack_frames import FrameCapture

WAIT_S = 5.0
KEY = secrets.token_bytes(32)


@contextmanager
def _server_and_sender(key: bytes | None) -> Iterator[tuple[MavlinkEndpoint, socket.socket]]:
    server = MavlinkEndpoint(LinkAddress("udp", "127.0.0.1", 0), serve=True, own_component_id=SIMULATOR_COMPONENT_ID,
                             peer_component_id=FSW_COMPONENT_ID, signing_key=key,
                             signing_link_id=SIMULATOR_SIGNING_LINK_ID)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    try:
        yield server, sender
    finally:
        sender.close()
        server.close()


def _fsw_frames(key: bytes | None) -> dict[str, bytes]:
    """Datagrams as the flight software (or a forger) would send them: hot messages, good and bad.
    Not ``sitl.bench.attack_frames``' kinds on purpose: fast_mavlink's encoder and the hot messages are what is
    compared."""
    genuine = new_link(FrameCapture(), FSW_COMPONENT_ID, key, FSW_SIGNING_LINK_ID)
    fast_mavlink.send_hil_actuator_controls(genuine, 10_000, (0.1, -0.2, 0.3, 0.0, 40.0),
                                            mavlink.MAV_MODE_FLAG_HIL_ENABLED, 1)
    genuine.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE)
    fast_mavlink.send_hil_actuator_controls(genuine, 20_000, (0.1, -0.2, 0.3, 0.0, 40.0),
                                            mavlink.MAV_MODE_FLAG_HIL_ENABLED, 1)
    answer, heartbeat, second = genuine.file.frames
    forger = new_link(FrameCapture(), FSW_COMPONENT_ID, secrets.token_bytes(32) if key else None, FSW_SIGNING_LINK_ID)
    forger.vfa_sensors_send(1, 2, 0.5, 0.1, -1.0, 3)
    unsigned = new_link(FrameCapture(), FSW_COMPONENT_ID, None, FSW_SIGNING_LINK_ID)
    unsigned.hil_actuator_controls_send(30_000, [0.0] * 16, 0, 0)
    foreign_component = new_link(FrameCapture(), SIMULATOR_COMPONENT_ID, key, FSW_SIGNING_LINK_ID)
    foreign_component.hil_actuator_controls_send(40_000, [1.0] * 16, 0, 0)
    bad_crc = bytearray(second)
    bad_crc[-(mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if key else 0) - 1] ^= 0x5A
    return {"answer": answer, "heartbeat": heartbeat, "replayed": answer, "second": second,
            "wrong_key": forger.file.frames[0], "unsigned": unsigned.file.frames[0],
            "foreign_component": foreign_component.file.frames[0], "bad_crc": bytes(bad_crc),
            "two_frames": answer + heartbeat, "truncated": second[:-3], "garbage": b"\xfd" + secrets.token_bytes(40)}


def _deliver_all(server: MavlinkEndpoint, sender: socket.socket, datagrams: dict[str, bytes],
                 poll: Callable[[MavlinkEndpoint], list]) -> list[tuple[str, list[str], dict[str, int], int]]:
    """Send each datagram, poll until it is received; per datagram (name, accepted types, drops, rx_packets)."""
    outcome = []
    for name, datagram in datagrams.items():
        counters = server.counters
        received, packets, dropped = counters.rx_datagrams, counters.rx_packets, dict(counters.dropped)
        sender.sendto(datagram, server.local_address)
        accepted: list = []
        deadline = time.monotonic() + WAIT_S
        while counters.rx_datagrams == received and time.monotonic() < deadline:
            accepted += poll(server)
        accepted += server.poll(0.0)
        assert counters.rx_datagrams == received + 1, f"{name} not received"
        drops = {reason: counters.dropped[reason] - dropped[reason] for reason in dropped
                 if counters.dropped[reason] != dropped[reason]}
        outcome.append((name, [message.get_type() for message in accepted], drops, counters.rx_packets - packets))
    return outcome


@pytest.mark.parametrize("key", [KEY, None], ids=["signed", "unsigned"])
def test_the_lockstep_wait_and_fast_framing_count_as_select_and_pymavlink_do(key: bytes | None,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    with _server_and_sender(key) as (server, sender):   # frames signed after the server started (else: replayed)
        waited = _deliver_all(server, sender, _fsw_frames(key), lambda endpoint: endpoint.poll(MAX_POLL_S))
        waited_counters = server.counters.to_dict()
    monkeypatch.setattr(fast_mavlink, "decode_frame", lambda data: None)   # every datagram through pymavlink
    with _server_and_sender(key) as (server, sender):
        selected = _deliver_all(server, sender, _fsw_frames(key), lambda endpoint: endpoint.poll(0.02))
        selected_counters = server.counters.to_dict()
    assert waited == selected
    assert waited_counters == selected_counters
    accepted = {name: types for name, types, _, _ in waited}
    assert accepted["answer"] == ["HIL_ACTUATOR_CONTROLS"] and accepted["second"] == ["HIL_ACTUATOR_CONTROLS"]
    if key is not None:
        drops = {name: drop for name, _, drop, _ in waited}
        assert drops["wrong_key"] == {"bad_signature": 1} and drops["replayed"] == {"replayed": 1}
        assert drops["unsigned"] == {"unsigned": 1} and drops["bad_crc"] == {"malformed": 1}


def test_a_lockstep_wait_returns_the_first_datagram_then_nothing_after_its_timeout() -> None:
    assert BLOCKING_RECEIVE_MIN_S <= MAX_POLL_S
    with _server_and_sender(KEY) as (server, sender):
        datagrams = _fsw_frames(KEY)
        sender.sendto(datagrams["answer"], server.local_address)
        sender.sendto(datagrams["heartbeat"], server.local_address)
        first = server.poll(MAX_POLL_S)
        second = server.poll(MAX_POLL_S)
        assert [m.get_type() for m in first] == ["HIL_ACTUATOR_CONTROLS"]
        assert [m.get_type() for m in second] == ["HEARTBEAT"]
        assert server.last_accepted_s is not None
        started = time.monotonic()
        assert server.poll(MAX_POLL_S) == []     # nothing came: the receive timeout ends the wait
        assert time.monotonic() - started < WAIT_S
        assert server.counters.rx_datagrams == 2 and server.counters.rx_packets == 2


def test_the_client_still_hears_only_its_server_while_waiting() -> None:
    with _server_and_sender(KEY) as (server, attacker):
        client = MavlinkEndpoint(LinkAddress("udp", "127.0.0.1", server.local_address[1]), serve=False,
                                 own_component_id=FSW_COMPONENT_ID, peer_component_id=SIMULATOR_COMPONENT_ID,
                                 signing_key=KEY, signing_link_id=FSW_SIGNING_LINK_ID, bind=("127.0.0.1", 0))
        try:
            forged = new_link(FrameCapture(), SIMULATOR_COMPONENT_ID, KEY, SIMULATOR_SIGNING_LINK_ID)
            forged.vfa_sensors_send(0, 0, 0.0, 0.0, 0.0, 0)
            attacker.sendto(forged.file.frames[0], client.local_address)
            deadline = time.monotonic() + WAIT_S
            while client.counters.rx_datagrams == 0 and time.monotonic() < deadline:
                assert client.poll(MAX_POLL_S) == []
            assert client.counters.dropped["foreign"] == 1 and client.counters.rx_packets == 0
            fast_mavlink.send_hil_actuator_controls(client.link, 0, (0.0,) * 5, 0, 0)   # sent, never blocking
            assert client.counters.tx_packets == 1
        finally:
            client.close()
