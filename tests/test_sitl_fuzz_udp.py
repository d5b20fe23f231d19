"""Bounded UDP fuzzing of the two SITL processes (project issue 10; proto/mavlink_endpoint.py, "Link
acceptance"; docs/security.md).

``vfa-sim serve`` and ``vfa-fsw run`` fly a short lockstep run, signed, paced at real time; while it
runs, one socket on 127.0.0.1 (a port of its own) sends both processes a seeded corpus
(``random.Random(SEED)``: the key, the random bytes and the mutations are the same every run) of
random bytes, truncated frames and valid frames that must be refused, signed and unsigned, and
valid frames mutated in place. The processes survive (exit 0, run completed), the plant trajectory
is bit for bit the undisturbed run's, and the counters add up. What is guaranteed, per datagram
(each holds one frame, or garbage):

- at the simulator (a signed server checks every frame, whatever its source): a valid unsigned
  frame is ``unsigned``; one signed with another key ``bad_signature``; one signed with the key
  before the processes started ``replayed``; one signed with the key from another (system,
  component) ``foreign``; a truncated frame, or bytes not starting with 0xFD, ``malformed``;
- a frame mutated in place, or random bytes after 0xFD, end in *some* drop reason: a mutation
  that keeps the CRC valid (chance 2^-16) can turn a frame into a foreign or unsigned one, never
  into an accepted one (the signature covers the rest, and the frames mutated were signed before
  the processes started);
- so: every fuzz datagram is counted exactly once (``rx_datagrams == rx_packets + sum(dropped)``;
  the drops grew by exactly the datagrams sent), each guaranteed reason grew by at least its
  group and at most its group plus the ambiguous ones, and nothing was accepted (the simulator
  accepted no more packets than the flight software sent, and the other way round);
- at the flight software (a client: it hears its server's address only) every fuzz datagram is
  ``foreign``, unparsed, and nothing else moves.
"""

from __future__ import annotations

import math
import random
import socket
import textwrap
from pathlib import Path
from typing import Any

import pytest

from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.mavlink_endpoint import DropReason
from sitl.bench.attack_frames import FOREIGN_SYSTEM_ID, FSW_RECEIVER, SIM_RECEIVER, FrameCapture, LinkRole, frame_sender
from sitl.bench.processes import ProcessPair
from sitl.bench.security import link_counters, send_paced, wait_link_up

pytestmark = pytest.mark.sitl

SEED = 20_240_610
FRAMES_PER_GROUP_TO_SIM = 40
FRAMES_PER_GROUP_TO_FSW = 15
RUN_TIMEOUT_S = 60.0
FUZZ_FROM_SIM_TIME_S = 0.5
DURATION_S = 3.0
RECORDED_TIMESTAMP_AGE = 10**6       # the mutated frames were signed 10 s (10 us ticks) before the test
RANDOM_BYTES_MAX = 300

#: group -> the one drop reason every datagram of it gets at the signed simulator
EXACT_GROUPS = {
    "unsigned": DropReason.UNSIGNED.value,
    "other_key": DropReason.BAD_SIGNATURE.value,
    "recorded": DropReason.REPLAYED.value,
    "foreign": DropReason.FOREIGN.value,
    "truncated": DropReason.MALFORMED.value,
    "random_without_marker": DropReason.MALFORMED.value,
}
#: groups whose datagrams end in one drop reason, which one not guaranteed
AMBIGUOUS_GROUPS = ("mutated_signed", "mutated_unsigned", "random_after_marker")


def _scenario(tmp_path: Path) -> Path:
    path = tmp_path / "fuzz.toml"
    path.write_text(textwrap.dedent(f"""
        [scenario]
        name = "fuzz"
        duration_s = {DURATION_S}
        [trim]
        eta_deg = 10.0
        [uncertainty]
        preset = "seed"
        [simulation]
        control_rate_hz = 100.0
    """))
    return path


class _FrameSource:
    """A MAVLink 2 sender writing to a capture; ``timestamp`` fixes the signature timestamps (pymavlink's
    own link: they then count up by one from it); None: the wall clock (``sitl.bench.attack_frames.frame_sender``).
    Its frames are not ``sitl.bench.attack_frames``' fixed ones on purpose: the fuzz draws every field from ``rng``."""

    def __init__(self, component_id: int, key: bytes | None, link_id: int,
                 system_id: int = mavlink_link.VEHICLE_SYSTEM_ID, timestamp: int | None = None) -> None:
        if timestamp is None:
            self.link, self.capture = frame_sender(component_id, key, link_id, system_id)
        else:
            self.capture = FrameCapture()
            self.link = mavlink.MAVLink(self.capture, srcSystem=system_id, srcComponent=component_id)
            if key is not None:
                mavlink_link.configure_signing(self.link, key, link_id)
                self.link.signing.timestamp = timestamp

    def frame(self, rng: random.Random) -> bytes:
        """One frame of a message the receiver's logic would act on, chosen by ``rng``."""
        link = self.link
        choice = rng.randrange(5)
        if choice == 0:
            link.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                rng.choice((mavlink.MAV_STATE_ACTIVE, mavlink.MAV_STATE_POWEROFF)))
        elif choice == 1:
            surfaces = [rng.choice((math.nan, math.inf, -math.inf, rng.uniform(-1.0, 1.0))) for _ in range(5)]
            link.hil_actuator_controls_send(rng.randrange(2**40), mavlink_link.actuator_controls(*surfaces), 0,
                                            rng.randrange(2))
        elif choice == 2:
            link.vfa_sensors_send(rng.randrange(2**40), rng.choice((2**32 - 1, rng.randrange(2**32))),
                                  rng.uniform(-10, 10), rng.uniform(-1, 1), rng.uniform(-100, 100), rng.randrange(8))
        elif choice == 3:
            link.vfa_sim_config_send(rng.choice((5_000, 20_000, 10_000)), rng.uniform(0, 100), rng.randrange(2),
                                     bytes(rng.choice(b"abcxyz") for _ in range(rng.randint(1, 32))))
        else:
            link.system_time_send(rng.randrange(2**50), rng.randrange(2**32))
        return self.capture.take()


def _mutated_in_place(frame: bytes, rng: random.Random) -> bytes:
    """``frame`` with 1..4 bytes changed where they are (XOR 1..255 or set to 0x00 / 0xFF / 0xFD)."""
    data = bytearray(frame)
    for position in rng.sample(range(len(data)), rng.randint(1, min(4, len(data)))):
        replacement = rng.choice((data[position] ^ rng.randint(1, 255), 0x00, 0xFF, mavlink.PROTOCOL_MARKER_V2))
        data[position] = replacement if replacement != data[position] else data[position] ^ 0x5A
    return bytes(data)


def fuzz_corpus(key: bytes, role: LinkRole, count: int, rng: random.Random) -> dict[str, list[bytes]]:
    """``count`` datagrams of every group of ``EXACT_GROUPS`` and ``AMBIGUOUS_GROUPS`` for ``role``'s
    receiver. Call it before the processes start: ``recorded`` and the frames that are mutated are
    signed with the key then (the mutated ones 10 s earlier still)."""
    peer, link_id = role.peer_component_id, role.peer_link_id
    recorded_timestamp = mavlink_link.signing_timestamp_now() - RECORDED_TIMESTAMP_AGE
    unsigned = _FrameSource(peer, None, link_id)
    other_key = _FrameSource(peer, rng.randbytes(32), link_id)
    recorded = [_FrameSource(peer, key, link_id), _FrameSource(peer, key, link_id + 30)]
    foreign = [_FrameSource(peer, key, link_id, system_id=FOREIGN_SYSTEM_ID),
               _FrameSource(role.own_component_id, key, link_id),
               _FrameSource(mavlink.MAV_COMP_ID_CAMERA, None, link_id)]
    old_signed = _FrameSource(peer, key, link_id, timestamp=recorded_timestamp)
    old_signed_other_stream = _FrameSource(peer, key, link_id + 31, timestamp=recorded_timestamp)

    def random_without_marker() -> bytes:
        data = rng.randbytes(rng.randint(1, RANDOM_BYTES_MAX))
        return data if data[0] != mavlink.PROTOCOL_MARKER_V2 else b"\x00" + data[1:]

    def truncated() -> bytes:
        frame = rng.choice((unsigned, *recorded)).frame(rng)
        return frame[: rng.randint(1, len(frame) - 1)]

    return {
        "unsigned": [unsigned.frame(rng) for _ in range(count)],
        "other_key": [other_key.frame(rng) for _ in range(count)],
        "recorded": [rng.choice(recorded).frame(rng) for _ in range(count)],
        "foreign": [rng.choice(foreign).frame(rng) for _ in range(count)],
        "truncated": [truncated() for _ in range(count)],
        "random_without_marker": [random_without_marker() for _ in range(count)],
        "mutated_signed": [_mutated_in_place(rng.choice((old_signed, old_signed_other_stream)).frame(rng), rng)
                           for _ in range(count)],
        "mutated_unsigned": [_mutated_in_place(unsigned.frame(rng), rng) for _ in range(count)],
        "random_after_marker": [bytes([mavlink.PROTOCOL_MARKER_V2]) + rng.randbytes(rng.randint(0, RANDOM_BYTES_MAX))
                                for _ in range(count)],
    }


def _dropped(summary: dict[str, Any]) -> dict[str, int]:
    return link_counters(summary)["dropped"]


def _assert_counted_once(summary: dict[str, Any], name: str) -> None:
    """``rx_datagrams == rx_packets + sum(dropped)`` (read defensively: the counter came with the link
    hardening; without it the drop totals below still hold)."""
    counters = link_counters(summary)
    if counters.get("rx_datagrams") is not None:
        assert counters["rx_datagrams"] == counters["rx_packets"] + sum(counters["dropped"].values()), (name, counters)


def test_fuzzed_datagrams_are_counted_once_refused_and_change_nothing(tmp_path: Path,
                                                                     small_gain_table_path: Path) -> None:
    rng = random.Random(SEED)
    key = rng.randbytes(32)
    scenario = _scenario(tmp_path)
    clean = ProcessPair(scenario, small_gain_table_path, tmp_path / "clean", signing_key_hex=key.hex(),
                        fsw_args=["--eta-cmd", "10"])
    with clean:
        clean.start()
        assert clean.wait(RUN_TIMEOUT_S) == (0, 0), clean.stderr("sim") + clean.stderr("fsw")
    clean_sim, clean_fsw = clean.summaries()
    for summary in (clean_sim, clean_fsw):   # the genuine traffic is never refused
        assert sum(_dropped(summary).values()) == 0, _dropped(summary)

    to_sim = fuzz_corpus(key, SIM_RECEIVER, FRAMES_PER_GROUP_TO_SIM, rng)
    to_fsw = fuzz_corpus(key, FSW_RECEIVER, FRAMES_PER_GROUP_TO_FSW, rng)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "fuzz", signing_key_hex=key.hex(), speedup=1.0,
                       fsw_args=["--eta-cmd", "10"])
    with pair, pair.observer() as session, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzzer:
        fuzzer.bind(("127.0.0.1", 0))
        datagrams = [(pair.link_port, datagram) for group in to_sim.values() for datagram in group]
        datagrams += [(pair.fsw_bind_port, datagram) for group in to_fsw.values() for datagram in group]
        rng.shuffle(datagrams)
        pair.start()
        assert wait_link_up(session, sim_time_s=FUZZ_FROM_SIM_TIME_S), pair.stderr("sim") + pair.stderr("fsw")
        assert send_paced(datagrams, fuzzer) == 0
        assert pair.sim.poll() is None and pair.fsw.poll() is None, "the run ended before the fuzzing did"
        codes = pair.wait(RUN_TIMEOUT_S)
    assert codes == (0, 0), f"exit codes {codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, fsw = pair.summaries()
    assert sim["completed"] and sim["final_answer_received"], sim["end_reason"]
    assert sim["trajectory_sha256"] == clean_sim["trajectory_sha256"]

    # the simulator: every fuzz datagram counted once, in the reason its group guarantees
    _assert_counted_once(sim, "vfa-sim")
    dropped = _dropped(sim)
    sent_to_sim = sum(len(group) for group in to_sim.values())
    ambiguous = sum(len(to_sim[group]) for group in AMBIGUOUS_GROUPS)
    assert sum(dropped.values()) == sent_to_sim, dropped
    for reason in dropped:
        guaranteed = sum(len(to_sim[group]) for group, expected in EXACT_GROUPS.items() if expected == reason)
        assert guaranteed <= dropped[reason] <= guaranteed + ambiguous, (reason, dropped)
    # a mutated frame has a broken CRC or signature, random bytes have no valid signature: never replayed
    assert dropped[DropReason.REPLAYED.value] == len(to_sim["recorded"]), dropped
    fsw_counters, sim_counters = link_counters(fsw), link_counters(sim)
    assert sim_counters["rx_packets"] <= fsw_counters["tx_packets"]   # nothing forged was accepted
    assert sim.get("non_finite_controls", 0) == 0 and sim["unexpected_answers"] == clean_sim["unexpected_answers"]

    # the flight software: every fuzz datagram is foreign (not from its server), unparsed
    _assert_counted_once(fsw, "vfa-fsw")
    sent_to_fsw = sum(len(group) for group in to_fsw.values())
    assert _dropped(fsw) == {**dict.fromkeys(_dropped(fsw), 0), DropReason.FOREIGN.value: sent_to_fsw}
    assert fsw_counters["rx_packets"] <= sim_counters["tx_packets"]
    for counter in ("out_of_window", "config_changes_ignored", "poweroff_ignored", "ignored_messages"):
        assert fsw.get(counter) == clean_fsw.get(counter), counter
