"""Hostile MAVLink 2 frames for the link between ``vfa-sim serve`` and ``vfa-fsw run`` (docs/security.md,
"Attack figures"; proto/mavlink_endpoint.py, "Link acceptance"; project issue 10; one module since
project issue 26, item 8).

It builds, for one receiver (``LinkRole``: the simulator ``SIM_RECEIVER`` or the flight software
``FSW_RECEIVER``), the datagrams of every kind of ``ATTACK_KINDS``: unsigned frames, frames signed
with another key, frames signed with the session key before the processes started (replays),
foreign (system, component) frames, truncated frames, random bytes, and the hostile contents a
frame would carry if it got past the link (NaN / +-inf HIL_ACTUATOR_CONTROLS, an out-of-window
VFA_SENSORS sample, a POWEROFF HEARTBEAT, a changed VFA_SIM_CONFIG). ``SIGNED_SERVER_REASON`` is the
drop reason each kind gets at a signed server, which checks every frame.

For whom: the security benchmark (``sitl.bench.security``, which sends these to the two processes
mid-run) and the tests, which build their frames with the same senders (``frame_sender``,
``FrameCapture``, the ``*_frame`` builders) instead of re-implementing them. Frames only: nothing
here opens a socket or starts a process, and it imports proto only.
"""

from __future__ import annotations

import math
import random
import secrets
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.mavlink_endpoint import DropReason

RANDOM_BYTES_MAX = 280
FOREIGN_SYSTEM_ID = 42
NEW_STREAM_LINK_ID_OFFSET = 40       # replay_new_stream: a signing link id the live peer does not use
OUT_OF_WINDOW_SEQ = 2**32 - 1
SPOOFED_PERIOD_US = 20_000
SPOOFED_SCENARIO = b"spoofed"

ATTACK_KINDS: dict[str, str] = {
    "unsigned": "HEARTBEAT from the right (system, component), unsigned",
    "wrong_key": "HEARTBEAT from the right (system, component), signed with another key",
    "replay_same_stream": "POWEROFF HEARTBEAT signed with the session key before the processes started, "
                          "the live peer's signing stream",
    "replay_new_stream": "the same, on a signing stream (link id) the peer never used",
    "foreign_system": "HEARTBEAT signed with the session key, fresh, from system 42",
    "foreign_component": "HEARTBEAT signed with the session key, fresh, from the receiver's own component",
    "truncated": "a prefix of a frame signed with the session key",
    "random_bytes": "1..280 random bytes (half of them starting with the MAVLink 2 marker 0xFD)",
    "nan_controls_unsigned": "HIL_ACTUATOR_CONTROLS with NaN / +-inf surfaces, unsigned",
    "nan_controls_wrong_key": "the same, signed with another key",
    "seq_out_of_window_unsigned": "VFA_SENSORS with seq 2^32-1, unsigned",
    "seq_out_of_window_wrong_key": "the same, signed with another key",
    "poweroff_unsigned": "HEARTBEAT MAV_STATE_POWEROFF, unsigned",
    "poweroff_wrong_key": "the same, signed with another key",
    "config_change_unsigned": "VFA_SIM_CONFIG at 50 Hz, real time, scenario 'spoofed', unsigned",
    "config_change_wrong_key": "the same, signed with another key",
}

#: The drop reason of each kind at a signed server (the simulator), which checks every frame.
SIGNED_SERVER_REASON: dict[str, str] = {
    kind: (DropReason.UNSIGNED if kind == "unsigned" or kind.endswith("_unsigned")
           else DropReason.BAD_SIGNATURE if kind == "wrong_key" or kind.endswith("_wrong_key")
           else DropReason.REPLAYED if kind.startswith("replay_")
           else DropReason.FOREIGN if kind.startswith("foreign_")
           else DropReason.MALFORMED).value
    for kind in ATTACK_KINDS
}


class FrameCapture:
    """A MAVLink transport keeping the packed frames instead of sending them."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))

    def take(self) -> bytes:
        """The newest frame (and forget them all)."""
        frame = self.frames[-1]
        self.frames.clear()
        return frame


@dataclass(frozen=True)
class LinkRole:
    """Who sends to a receiver: the peer it expects (component, signing link id) and its own component."""

    receiver: str            # "sim" or "fsw"
    peer_component_id: int
    peer_link_id: int
    own_component_id: int


SIM_RECEIVER = LinkRole("sim", mavlink_link.FSW_COMPONENT_ID, mavlink_link.FSW_SIGNING_LINK_ID,
                        mavlink_link.SIMULATOR_COMPONENT_ID)
FSW_RECEIVER = LinkRole("fsw", mavlink_link.SIMULATOR_COMPONENT_ID, mavlink_link.SIMULATOR_SIGNING_LINK_ID,
                        mavlink_link.FSW_COMPONENT_ID)
RECEIVERS = {"sim": SIM_RECEIVER, "fsw": FSW_RECEIVER}


def frame_sender(component_id: int, key: bytes | None, link_id: int,
                 system_id: int = mavlink_link.VEHICLE_SYSTEM_ID) -> tuple[mavlink.MAVLink, FrameCapture]:
    """A MAVLink 2 sender (signed with ``key`` if given, wall-clock timestamps) writing to a capture."""
    capture = FrameCapture()
    link = mavlink_link.new_link(capture, component_id, key, link_id)
    link.srcSystem = system_id
    return link, capture


def heartbeat_frame(link: mavlink.MAVLink, capture: FrameCapture, state: int = mavlink.MAV_STATE_ACTIVE) -> bytes:
    """A HEARTBEAT (generic, HIL enabled) in ``state`` (``MAV_STATE_POWEROFF``: the simulator's end of a run)."""
    link.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, mavlink.MAV_MODE_FLAG_HIL_ENABLED,
                        0, state)
    return capture.take()


def non_finite_controls_frame(link: mavlink.MAVLink, capture: FrameCapture, index: int) -> bytes:
    """A lockstep HIL_ACTUATOR_CONTROLS whose surface ``index % 5`` and thrust are NaN, +inf or -inf
    (by ``index``), the others 0."""
    bad = (math.nan, math.inf, -math.inf)
    surfaces = [bad[(index + i) % len(bad)] if i == index % 5 or i == 4 else 0.0 for i in range(5)]
    link.hil_actuator_controls_send(10_000 * (index + 1), mavlink_link.actuator_controls(*surfaces),
                                    mavlink.MAV_MODE_FLAG_HIL_ENABLED, mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)
    return capture.take()


def out_of_window_sample_frame(link: mavlink.MAVLink, capture: FrameCapture, index: int) -> bytes:
    """A lockstep VFA_SENSORS sample with seq ``OUT_OF_WINDOW_SEQ`` (never the next one)."""
    link.vfa_sensors_send(10_000 * (index + 1), OUT_OF_WINDOW_SEQ, 5.0, 1.0, 50.0, mavlink.VFA_SENSOR_FLAGS_LOCKSTEP)
    return capture.take()


def changed_config_frame(link: mavlink.MAVLink, capture: FrameCapture) -> bytes:
    """A VFA_SIM_CONFIG unlike the run's: period ``SPOOFED_PERIOD_US``, real time, scenario 'spoofed'."""
    link.vfa_sim_config_send(SPOOFED_PERIOD_US, 1.0, 0, SPOOFED_SCENARIO)
    return capture.take()


def recorded_frames(key: bytes, role: LinkRole, count: int) -> dict[str, list[bytes]]:
    """Frames signed with the session key *now*: call it before the processes start, and they are
    the capture of an earlier session replayed (kinds ``replay_same_stream``, ``replay_new_stream``)."""
    same, same_capture = frame_sender(role.peer_component_id, key, role.peer_link_id)
    new, new_capture = frame_sender(role.peer_component_id, key, role.peer_link_id + NEW_STREAM_LINK_ID_OFFSET)
    return {
        "replay_same_stream": [heartbeat_frame(same, same_capture, mavlink.MAV_STATE_POWEROFF) for _ in range(count)],
        "replay_new_stream": [heartbeat_frame(new, new_capture, mavlink.MAV_STATE_POWEROFF) for _ in range(count)],
    }


def attack_frames(key: bytes, role: LinkRole, count: int, rng: random.Random,
                  recorded: Mapping[str, list[bytes]]) -> dict[str, list[bytes]]:
    """``count`` datagrams of every kind of ``ATTACK_KINDS`` for the receiver ``role``; ``recorded``:
    the replay kinds (``recorded_frames``, made before the processes started)."""
    wrong_key = secrets.token_bytes(mavlink_link.SIGNING_KEY_BYTES)
    peer, link_id = role.peer_component_id, role.peer_link_id
    unsigned = frame_sender(peer, None, link_id)
    forged = frame_sender(peer, wrong_key, link_id)
    genuine = frame_sender(peer, key, link_id + NEW_STREAM_LINK_ID_OFFSET + 1)
    foreign_system = frame_sender(peer, key, link_id, system_id=FOREIGN_SYSTEM_ID)
    foreign_component = frame_sender(role.own_component_id, key, link_id)

    def truncated() -> bytes:
        frame = heartbeat_frame(*genuine) if rng.random() < 0.5 else non_finite_controls_frame(*genuine, 0)
        return frame[: rng.randint(1, len(frame) - 1)]

    def random_bytes() -> bytes:
        data = rng.randbytes(rng.randint(1, RANDOM_BYTES_MAX))
        return bytes([mavlink.PROTOCOL_MARKER_V2]) + data[1:] if rng.random() < 0.5 else data

    builders: dict[str, Callable[[int], bytes]] = {
        "unsigned": lambda i: heartbeat_frame(*unsigned),
        "wrong_key": lambda i: heartbeat_frame(*forged),
        "foreign_system": lambda i: heartbeat_frame(*foreign_system),
        "foreign_component": lambda i: heartbeat_frame(*foreign_component),
        "truncated": lambda i: truncated(),
        "random_bytes": lambda i: random_bytes(),
        "nan_controls_unsigned": lambda i: non_finite_controls_frame(*unsigned, i),
        "nan_controls_wrong_key": lambda i: non_finite_controls_frame(*forged, i),
        "seq_out_of_window_unsigned": lambda i: out_of_window_sample_frame(*unsigned, i),
        "seq_out_of_window_wrong_key": lambda i: out_of_window_sample_frame(*forged, i),
        "poweroff_unsigned": lambda i: heartbeat_frame(*unsigned, mavlink.MAV_STATE_POWEROFF),
        "poweroff_wrong_key": lambda i: heartbeat_frame(*forged, mavlink.MAV_STATE_POWEROFF),
        "config_change_unsigned": lambda i: changed_config_frame(*unsigned),
        "config_change_wrong_key": lambda i: changed_config_frame(*forged),
    }
    frames = {kind: [builder(i) for i in range(count)] for kind, builder in builders.items()}
    frames.update({kind: list(recorded[kind][:count]) for kind in ("replay_same_stream", "replay_new_stream")})
    return {kind: frames[kind] for kind in ATTACK_KINDS}


__all__ = [
    "ATTACK_KINDS", "FOREIGN_SYSTEM_ID", "FSW_RECEIVER", "NEW_STREAM_LINK_ID_OFFSET", "OUT_OF_WINDOW_SEQ",
    "RANDOM_BYTES_MAX", "RECEIVERS", "SIGNED_SERVER_REASON", "SIM_RECEIVER", "SPOOFED_PERIOD_US", "SPOOFED_SCENARIO",
    "FrameCapture", "LinkRole", "attack_frames", "changed_config_frame", "frame_sender", "heartbeat_frame",
    "non_finite_controls_frame", "out_of_window_sample_frame", "recorded_frames",
]
