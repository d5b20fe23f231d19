"""The attack-frame factory ``sitl.bench.attack_frames`` (project issue 26, item 8; docs/security.md, "Attack
figures"): every kind of ``ATTACK_KINDS`` is what its description says, decoded by pymavlink's own
parser (message, fields, sender, signed or not, and with which key), and a signed server on a real
127.0.0.1 socket drops each datagram once, as ``SIGNED_SERVER_REASON`` says. No processes; bounded waits.
"""

from __future__ import annotations

import hashlib
import math
import random
import secrets
import socket
import time

import pytest

from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.mavlink_endpoint import DropReason, LinkAddress, MavlinkEndpoint
from sitl.bench.attack_frames import (
    ATTACK_KINDS,
    FOREIGN_SYSTEM_ID,
    FSW_RECEIVER,
    NEW_STREAM_LINK_ID_OFFSET,
    OUT_OF_WINDOW_SEQ,
    RANDOM_BYTES_MAX,
    RECEIVERS,
    SIGNED_SERVER_REASON,
    SIM_RECEIVER,
    SPOOFED_PERIOD_US,
    SPOOFED_SCENARIO,
    FrameCapture,
    LinkRole,
    attack_frames,
    frame_sender,
    heartbeat_frame,
    non_finite_controls_frame,
    recorded_frames,
)

COUNT = 6
SEED = 26
WAIT_S = 5.0
SIGNATURE_BYTES = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN   # link id (1), timestamp (6), signature (6)

#: kind -> (message type, signed with: "none", "key" (the session key) or "other")
WHOLE_FRAME_KINDS = {
    "unsigned": ("HEARTBEAT", "none"),
    "wrong_key": ("HEARTBEAT", "other"),
    "replay_same_stream": ("HEARTBEAT", "key"),
    "replay_new_stream": ("HEARTBEAT", "key"),
    "foreign_system": ("HEARTBEAT", "key"),
    "foreign_component": ("HEARTBEAT", "key"),
    "nan_controls_unsigned": ("HIL_ACTUATOR_CONTROLS", "none"),
    "nan_controls_wrong_key": ("HIL_ACTUATOR_CONTROLS", "other"),
    "seq_out_of_window_unsigned": ("VFA_SENSORS", "none"),
    "seq_out_of_window_wrong_key": ("VFA_SENSORS", "other"),
    "poweroff_unsigned": ("HEARTBEAT", "none"),
    "poweroff_wrong_key": ("HEARTBEAT", "other"),
    "config_change_unsigned": ("VFA_SIM_CONFIG", "none"),
    "config_change_wrong_key": ("VFA_SIM_CONFIG", "other"),
}


def _decoded(frame: bytes) -> mavlink.MAVLink_message:
    """pymavlink's parser (a fresh one, no signing: it checks framing and CRC, not signatures)."""
    parser = mavlink.MAVLink(FrameCapture())
    messages = parser.parse_buffer(frame)
    assert messages is not None and len(messages) == 1, messages
    return messages[0]


def _signed_with(frame: bytes, key: bytes) -> bool:
    """Whether the MAVLink 2 signature of ``frame`` is valid for ``key`` (SHA-256 of key + frame
    without the 6 signature bytes, first 6 bytes)."""
    return hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


def _frames_for(role: LinkRole, key: bytes, count: int = COUNT) -> dict[str, list[bytes]]:
    recorded = recorded_frames(key, role, count)
    return attack_frames(key, role, count, random.Random(SEED), recorded)


def test_every_kind_has_count_datagrams_and_a_signed_server_reason() -> None:
    assert set(WHOLE_FRAME_KINDS) | {"truncated", "random_bytes"} == set(ATTACK_KINDS)
    assert set(SIGNED_SERVER_REASON) == set(ATTACK_KINDS)
    assert set(SIGNED_SERVER_REASON.values()) <= {reason.value for reason in DropReason}
    key = secrets.token_bytes(mavlink_link.SIGNING_KEY_BYTES)
    for role in RECEIVERS.values():
        frames = _frames_for(role, key)
        assert list(frames) == list(ATTACK_KINDS)
        assert all(len(batch) == COUNT for batch in frames.values())


@pytest.mark.parametrize("role", [SIM_RECEIVER, FSW_RECEIVER], ids=["to_sim", "to_fsw"])
def test_each_kind_decodes_to_the_message_it_claims_signed_as_it_claims(role: LinkRole) -> None:
    key = secrets.token_bytes(mavlink_link.SIGNING_KEY_BYTES)
    frames = _frames_for(role, key)
    for kind, (message_type, signer) in WHOLE_FRAME_KINDS.items():
        for index, frame in enumerate(frames[kind]):
            message = _decoded(frame)
            header = message.get_header()
            assert message.get_type() == message_type, kind
            assert frame[0] == mavlink.PROTOCOL_MARKER_V2
            signed = bool(header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)
            assert signed == (signer != "none"), kind
            if signed:
                assert _signed_with(frame, key) == (signer == "key"), kind
            system = FOREIGN_SYSTEM_ID if kind == "foreign_system" else mavlink_link.VEHICLE_SYSTEM_ID
            component = role.own_component_id if kind == "foreign_component" else role.peer_component_id
            assert (header.srcSystem, header.srcComponent) == (system, component), kind
            if kind == "replay_new_stream":
                assert frame[-SIGNATURE_BYTES] == role.peer_link_id + NEW_STREAM_LINK_ID_OFFSET
            elif signed:
                assert frame[-SIGNATURE_BYTES] == role.peer_link_id, kind
            if message_type == "HEARTBEAT":
                poweroff = kind.startswith(("poweroff_", "replay_"))
                assert message.system_status == (mavlink.MAV_STATE_POWEROFF if poweroff else mavlink.MAV_STATE_ACTIVE)
            elif message_type == "HIL_ACTUATOR_CONTROLS":
                surfaces = mavlink_link.plant_inputs(message.controls)
                assert not math.isfinite(surfaces[4]) and not math.isfinite(surfaces[index % 5]), surfaces
                assert message.flags == mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
            elif message_type == "VFA_SENSORS":
                assert message.seq == OUT_OF_WINDOW_SEQ
            else:
                assert (message.sample_period_us, message.speedup, message.lockstep) == (SPOOFED_PERIOD_US, 1.0, 0)
                assert message.scenario == SPOOFED_SCENARIO.decode()


def test_truncated_frames_are_cut_signed_frames_and_random_bytes_are_bounded() -> None:
    key = secrets.token_bytes(mavlink_link.SIGNING_KEY_BYTES)
    frames = _frames_for(SIM_RECEIVER, key, count=40)
    sender = frame_sender(SIM_RECEIVER.peer_component_id, key, SIM_RECEIVER.peer_link_id)
    longest = max(len(heartbeat_frame(*sender)), len(non_finite_controls_frame(*sender, 0)))
    for frame in frames["truncated"]:
        assert frame[0] == mavlink.PROTOCOL_MARKER_V2 and 1 <= len(frame) < longest
        assert not [message for message in mavlink.MAVLink(FrameCapture()).parse_buffer(frame) or []
                    if message.get_type() != "BAD_DATA"]
    assert all(1 <= len(data) <= RANDOM_BYTES_MAX for data in frames["random_bytes"])
    assert any(data[0] == mavlink.PROTOCOL_MARKER_V2 for data in frames["random_bytes"])
    # the rng decides the unkeyed content: the same seed, the same truncations and random bytes
    again = _frames_for(SIM_RECEIVER, key, count=40)
    assert [len(frame) for frame in again["truncated"]] == [len(frame) for frame in frames["truncated"]]
    assert again["random_bytes"] == frames["random_bytes"]


@pytest.mark.parametrize("role", [SIM_RECEIVER, FSW_RECEIVER], ids=["to_sim", "to_fsw"])
def test_a_signed_server_drops_every_datagram_once_as_signed_server_reason_says(role: LinkRole) -> None:
    key = secrets.token_bytes(mavlink_link.SIGNING_KEY_BYTES)
    recorded = recorded_frames(key, role, COUNT)
    time.sleep(0.02)   # the receiver starts strictly after the recording (the replay kinds)
    server = MavlinkEndpoint(LinkAddress("udp", "127.0.0.1", 0), serve=True, own_component_id=role.own_component_id,
                             peer_component_id=role.peer_component_id, signing_key=key,
                             signing_link_id=role.peer_link_id + 1)
    frames = attack_frames(key, role, COUNT, random.Random(SEED), recorded)
    expected = dict.fromkeys((reason.value for reason in DropReason), 0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            for kind, batch in frames.items():
                before = dict(server.counters.dropped)
                for datagram in batch:
                    attacker.sendto(datagram, server.local_address)
                received = server.counters.rx_datagrams + len(batch)
                deadline = time.monotonic() + WAIT_S
                accepted: list = []
                while server.counters.rx_datagrams < received and time.monotonic() < deadline:
                    accepted += server.poll(0.02)
                assert accepted == [] and server.counters.rx_packets == 0, kind
                grown = {reason: server.counters.dropped[reason] - before[reason] for reason in before}
                assert grown == {**dict.fromkeys(before, 0), DropReason(SIGNED_SERVER_REASON[kind]): COUNT}, kind
                expected[SIGNED_SERVER_REASON[kind]] += COUNT
        counters = server.counters.to_dict()
        assert counters["rx_datagrams"] == COUNT * len(ATTACK_KINDS) == sum(expected.values())
        assert {reason: counters["dropped"][reason] for reason in expected} == expected
    finally:
        server.close()
