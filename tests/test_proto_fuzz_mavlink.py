"""Property-based tests (hypothesis) of the MAVLink receive path, without processes (project issue 10;
``proto/mavlink_endpoint.py``, "Link acceptance").

- parsing and acceptance (the endpoint's frame parser and ``PacketFilter.accept``) of random bytes,
  mutated valid signed frames, truncated frames and concatenations never raise, count every
  parsed message exactly once (accepted or one drop reason), and accept nothing that is not a
  whole frame signed with the key from the expected peer;
- a signed server's datagram path through a real UDP socket pair on 127.0.0.1: datagrams built
  from frames whose fate is known (fresh, recorded before the receiver started, replayed,
  unsigned, signed with another key, foreign, MAVLink 1, truncated, concatenated) end exactly as
  a model of the documented rules says, datagram by datagram; random and mutated datagrams are
  never accepted, each is counted, and they leave the replay state as it was (a fresh frame is
  then accepted exactly once and its replay refused);
- the UDP source lock: a client counts anything from another address than its server's as one
  ``foreign``, unparsed; an unsigned server does the same once it has a peer.

The frames are deterministic: a fixed key, fixed signature timestamps, and the receiver's start
timestamp set to a fixed value, so a failing example replays exactly. Sockets on 127.0.0.1,
ephemeral ports, bounded waits.
"""

from __future__ import annotations

import math
import socket
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.mavlink_endpoint import DropReason, LinkAddress, LinkCounters, MavlinkEndpoint, PacketFilter, _FrameParser
from proto.mavlink_link import (
    FSW_COMPONENT_ID,
    FSW_SIGNING_LINK_ID,
    SIMULATOR_COMPONENT_ID,
    SIMULATOR_SIGNING_LINK_ID,
    VEHICLE_SYSTEM_ID,
)
from sitl.bench.attack_frames import FOREIGN_SYSTEM_ID, FrameCapture

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
RECEIVER_START = 10**12          # the receivers' start timestamp (10 us ticks since 2015), fixed
FRESH_TIMESTAMP = RECEIVER_START + 1_000
POOL_SIZE = 12
WAIT_S = 5.0
MAX_DATAGRAM_BYTES = 2_000


@dataclass(frozen=True)
class Frame:
    """One packed frame and what a receiver needs to know to judge it."""

    data: bytes
    system_id: int
    component_id: int
    key: bytes | None          # signed with (None: unsigned)
    link_id: int
    timestamp: int | None      # signature timestamp
    version: int = 2


def _frames(count: int, component_id: int, key: bytes | None, link_id: int, first_timestamp: int,
            system_id: int = VEHICLE_SYSTEM_ID, step: int = 10, version: int = 2) -> list[Frame]:
    """``count`` frames (HEARTBEATs and HIL_ACTUATOR_CONTROLS, some non-finite) with signature timestamps
    ``first_timestamp + step * i`` (pymavlink's own link: the timestamps are exactly these).

    Not ``sitl.bench.attack_frames.frame_sender`` on purpose: its timestamps follow the wall clock, and an
    example must replay exactly."""
    frames = []
    for index in range(count):
        capture = FrameCapture()
        link = mavlink.MAVLink(capture, srcSystem=system_id, srcComponent=component_id)
        timestamp = first_timestamp + step * index
        if key is not None:
            mavlink_link.configure_signing(link, key, link_id)
            link.signing.timestamp = timestamp
        link.seq = index % 256
        if index % 2 or version == 1:
            link.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_POWEROFF if index % 3 == 0 else mavlink.MAV_STATE_ACTIVE,
                                force_mavlink1=version == 1)
        else:
            surfaces = (0.01 * index, math.nan if index % 4 == 0 else 0.0, -0.02, 0.0, 1.0)
            link.hil_actuator_controls_send(10_000 * index, mavlink_link.actuator_controls(*surfaces), 0, 0)
        frames.append(Frame(capture.frames[0], system_id, component_id, key, link_id,
                            timestamp if key is not None else None, version))
    return frames


def _pools(peer: int, peer_link_id: int, own: int) -> dict[str, list[Frame]]:
    """Frames for a receiver expecting ``peer``: fresh ones on two streams, ones signed before the
    receiver started on the live stream and on a stream of their own, and refused kinds."""
    return {
        "fresh": _frames(POOL_SIZE, peer, KEY, peer_link_id, FRESH_TIMESTAMP),
        "fresh_other_stream": _frames(POOL_SIZE, peer, KEY, peer_link_id + 10, FRESH_TIMESTAMP + 5),
        "recorded": _frames(POOL_SIZE, peer, KEY, peer_link_id, RECEIVER_START - 10 * POOL_SIZE),
        "recorded_new_stream": _frames(POOL_SIZE, peer, KEY, peer_link_id + 20, RECEIVER_START - 10 * POOL_SIZE),
        "unsigned": _frames(POOL_SIZE, peer, None, peer_link_id, 0),
        "other_key": _frames(POOL_SIZE, peer, OTHER_KEY, peer_link_id, FRESH_TIMESTAMP),
        "foreign_system": _frames(POOL_SIZE, peer, KEY, peer_link_id, FRESH_TIMESTAMP, system_id=FOREIGN_SYSTEM_ID),
        "foreign_component": _frames(POOL_SIZE, own, KEY, peer_link_id, FRESH_TIMESTAMP),
        "mavlink1": _frames(POOL_SIZE, peer, None, peer_link_id, 0, version=1),
    }


SERVER_POOLS = _pools(FSW_COMPONENT_ID, FSW_SIGNING_LINK_ID, SIMULATOR_COMPONENT_ID)      # the simulator's side
CLIENT_POOLS = _pools(SIMULATOR_COMPONENT_ID, SIMULATOR_SIGNING_LINK_ID, FSW_COMPONENT_ID)  # the flight software's
SIGNED_GENUINE = [*SERVER_POOLS["fresh"], *SERVER_POOLS["fresh_other_stream"]]


# -- the model: the documented acceptance rules ------------------------------------------------------

class AcceptanceModel:
    """What a receiver expecting (``VEHICLE_SYSTEM_ID``, ``peer``) with ``key`` does with each frame
    (proto/mavlink_endpoint.py docstring, "acceptance"), and with a datagram ("a datagram's garbage
    counts once"; "a datagram starts with a frame")."""

    def __init__(self, peer: int, key: bytes | None) -> None:
        self.peer, self.key = peer, key
        self.streams: dict[tuple[int, int, int], int] = {}

    def frame(self, frame: Frame) -> str | None:
        """The drop reason, or None: accepted (the stream's timestamp advances)."""
        if (frame.system_id, frame.component_id) != (VEHICLE_SYSTEM_ID, self.peer):
            return DropReason.FOREIGN.value
        if self.key is None:
            return None
        if frame.key is None:
            return DropReason.UNSIGNED.value
        if frame.key != self.key:
            return DropReason.BAD_SIGNATURE.value
        stream = (frame.link_id, frame.system_id, frame.component_id)
        last = self.streams.get(stream)
        assert frame.timestamp is not None
        if (last is not None and frame.timestamp <= last) or (last is None and frame.timestamp < RECEIVER_START):
            return DropReason.REPLAYED.value
        self.streams[stream] = frame.timestamp
        return None

    def datagram(self, frames: list[Frame], tail: bytes, lead: bytes) -> tuple[list[Frame], Counter[str]]:
        """(accepted frames, drops by reason) of the datagram ``lead + frames + tail``: ``lead`` is
        garbage not starting with 0xFD (the whole datagram is one ``malformed``), ``tail`` a truncated
        frame (one ``malformed`` after the whole frames)."""
        data = lead + b"".join(frame.data for frame in frames) + tail
        drops: Counter[str] = Counter()
        if not data or data[0] != mavlink.PROTOCOL_MARKER_V2:
            drops[DropReason.MALFORMED.value] += 1
            return [], drops
        accepted, garbage = [], bool(tail)
        for frame in frames:
            if frame.version != 2:
                garbage = True
                continue
            reason = self.frame(frame)
            if reason is None:
                accepted.append(frame)
            else:
                drops[reason] += 1
        if garbage:
            drops[DropReason.MALFORMED.value] += 1
        return accepted, drops


# -- strategies -----------------------------------------------------------------------------------

def _pool_frames(pools: dict[str, list[Frame]]) -> st.SearchStrategy[Frame]:
    return st.sampled_from(sorted(pools)).flatmap(lambda name: st.sampled_from(pools[name]))


@st.composite
def modelled_datagrams(draw: st.DrawFn, pools: dict[str, list[Frame]]) -> tuple[list[Frame], bytes, bytes]:
    """(frames, truncated tail, leading garbage) of one datagram; a frame may repeat (a replay)."""
    frames = draw(st.lists(_pool_frames(pools), min_size=0, max_size=4))
    tail = b""
    if draw(st.integers(0, 3)) == 0:
        cut = draw(_pool_frames(pools)).data
        tail = cut[: draw(st.integers(1, len(cut) - 1))]
    lead = b""
    if draw(st.integers(0, 7)) == 0:
        lead = draw(st.binary(min_size=1, max_size=20).filter(lambda data: data[0] != mavlink.PROTOCOL_MARKER_V2))
    if not frames and not tail and not lead and draw(st.booleans()):
        frames = [draw(_pool_frames(pools))]
    return frames, tail, lead


@st.composite
def mutated_frames(draw: st.DrawFn, frames: list[Frame]) -> tuple[Frame, bytes]:
    """(a valid signed frame, that frame with 1..4 bytes changed in place, each XOR 1..255)."""
    frame = draw(st.sampled_from(frames))
    data = bytearray(frame.data)
    positions = draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=4, unique=True))
    for position in positions:
        data[position] ^= draw(st.integers(1, 255))
    return frame, bytes(data)


@st.composite
def hostile_bytes(draw: st.DrawFn) -> bytes:
    """Random bytes, random bytes after the MAVLink 2 marker, mutated, truncated or concatenated frames."""
    kind = draw(st.sampled_from(("random", "marker", "mutated", "truncated", "concatenated")))
    if kind == "random":
        return draw(st.binary(max_size=600))
    if kind == "marker":
        return bytes([mavlink.PROTOCOL_MARKER_V2]) + draw(st.binary(max_size=300))
    if kind == "mutated":
        return draw(mutated_frames(SIGNED_GENUINE))[1]
    if kind == "truncated":
        frame = draw(st.sampled_from(SIGNED_GENUINE)).data
        return frame[: draw(st.integers(0, len(frame) - 1))]
    parts = draw(st.lists(st.one_of(st.sampled_from(SIGNED_GENUINE).map(lambda frame: frame.data),
                                    mutated_frames(SIGNED_GENUINE).map(lambda pair: pair[1]),
                                    st.binary(max_size=40)), min_size=2, max_size=5))
    return b"".join(parts)


# -- sockets ----------------------------------------------------------------------------------------

def _server(key: bytes | None) -> MavlinkEndpoint:
    endpoint = MavlinkEndpoint(LinkAddress("udp", "127.0.0.1", 0), serve=True, own_component_id=SIMULATOR_COMPONENT_ID,
                               peer_component_id=FSW_COMPONENT_ID, signing_key=key,
                               signing_link_id=SIMULATOR_SIGNING_LINK_ID)
    endpoint.filter.started_timestamp = RECEIVER_START
    return endpoint


def _client(server_port: int, key: bytes | None) -> MavlinkEndpoint:
    endpoint = MavlinkEndpoint(LinkAddress("udp", "127.0.0.1", server_port), serve=False,
                               own_component_id=FSW_COMPONENT_ID, peer_component_id=SIMULATOR_COMPONENT_ID,
                               signing_key=key, signing_link_id=FSW_SIGNING_LINK_ID, bind=("127.0.0.1", 0))
    endpoint.filter.started_timestamp = RECEIVER_START
    return endpoint


@contextmanager
def _udp_socket() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", 0))
        yield sock
    finally:
        sock.close()


def _counted(counters: LinkCounters) -> int:
    return counters.rx_packets + sum(counters.dropped.values())


def _deliver(endpoint: MavlinkEndpoint, sender: socket.socket, datagram: bytes) -> tuple[list, Counter[str], int]:
    """Send one datagram to ``endpoint`` and poll until it is received: (accepted messages, drops by
    reason, rx_packets increase)."""
    counters = endpoint.counters
    received, packets, dropped = counters.rx_datagrams, counters.rx_packets, dict(counters.dropped)
    sender.sendto(datagram, endpoint.local_address)
    accepted: list = []
    deadline = time.monotonic() + WAIT_S
    while counters.rx_datagrams == received and time.monotonic() < deadline:
        accepted += endpoint.poll(0.02)
    accepted += endpoint.poll(0.0)
    assert counters.rx_datagrams == received + 1, f"datagram {datagram.hex()} not received within {WAIT_S:g} s"
    drops = Counter({reason: counters.dropped[reason] - dropped[reason] for reason in dropped
                     if counters.dropped[reason] != dropped[reason]})
    return accepted, drops, counters.rx_packets - packets


# -- parsing and PacketFilter.accept, no sockets -----------------------------------------------------

@FUZZ
@given(data=hostile_bytes(), key=st.sampled_from([KEY, None]))
def test_parsing_and_acceptance_never_raise_and_count_every_message_once(data: bytes, key: bytes | None) -> None:
    counters = LinkCounters()
    packet_filter = PacketFilter(FSW_COMPONENT_ID, key, counters)
    packet_filter.started_timestamp = RECEIVER_START
    messages = _FrameParser().feed(data)
    accepted = [message for message in messages if packet_filter.accept(message)]
    assert counters.rx_packets == len(accepted)
    assert _counted(counters) == len(messages)
    whole_genuine = {frame.data for frame in SIGNED_GENUINE}
    for message in accepted:   # only whole frames from the peer; signed: only with the key
        frame = bytes(message.get_msgbuf())
        assert frame[0] == mavlink.PROTOCOL_MARKER_V2
        assert (message.get_srcSystem(), message.get_srcComponent()) == (VEHICLE_SYSTEM_ID, FSW_COMPONENT_ID)
        if key is not None:
            assert frame in whole_genuine and frame in data


@FUZZ
@given(mutation=mutated_frames(SIGNED_GENUINE))
def test_a_mutated_signed_frame_is_refused_and_the_original_then_accepted_once(mutation: tuple[Frame, bytes]) -> None:
    original, mutated = mutation
    counters = LinkCounters()
    packet_filter = PacketFilter(FSW_COMPONENT_ID, KEY, counters)
    packet_filter.started_timestamp = RECEIVER_START
    parser = _FrameParser()
    messages = parser.feed(mutated)
    assert not any(packet_filter.accept(message) for message in messages)
    signature_block_only = all(a == b for a, b in zip(original.data[:-13], mutated[:-13], strict=True))
    if signature_block_only:   # the CRC covers everything else: the signature check refuses it
        assert counters.dropped == {**dict.fromkeys(counters.dropped, 0), DropReason.BAD_SIGNATURE.value: 1}
    parser.reset()
    (message,) = parser.feed(original.data)
    assert packet_filter.accept(message)   # the refused copy did not advance the stream's timestamp
    (again,) = parser.feed(original.data)
    dropped = counters.dropped[DropReason.REPLAYED.value]
    assert not packet_filter.accept(again) and counters.dropped[DropReason.REPLAYED.value] == dropped + 1


# -- the datagram path through a real socket ------------------------------------------------------------

@FUZZ
@given(datagrams=st.lists(modelled_datagrams(SERVER_POOLS), min_size=1, max_size=6))
def test_a_signed_server_ends_each_datagram_as_the_rules_say(
        datagrams: list[tuple[list[Frame], bytes, bytes]]) -> None:
    model = AcceptanceModel(FSW_COMPONENT_ID, KEY)
    server = _server(KEY)
    try:
        with _udp_socket() as sender:
            for frames, tail, lead in datagrams:
                data = lead + b"".join(frame.data for frame in frames) + tail
                expected_accepted, expected_drops = model.datagram(frames, tail, lead)
                accepted, drops, new_packets = _deliver(server, sender, data)
                assert drops == expected_drops, (data.hex(), [f.data.hex() for f in frames])
                assert new_packets == len(expected_accepted) == len(accepted)
                assert [bytes(message.get_msgbuf()) for message in accepted] == [f.data for f in expected_accepted]
        counters = server.counters
        assert counters.rx_datagrams == len(datagrams)
        if all(len(frames) + bool(tail) + bool(lead) == 1 for frames, tail, lead in datagrams):
            assert counters.rx_datagrams == _counted(counters)   # one-frame datagrams: one count each
    finally:
        server.close()


@FUZZ
@given(genuine=st.sampled_from(SERVER_POOLS["fresh"]), twice=st.booleans())
def test_a_valid_signed_frame_is_accepted_exactly_once_and_its_replay_refused(genuine: Frame, twice: bool) -> None:
    """Also within one datagram (the frame twice in a row)."""
    server = _server(KEY)
    try:
        with _udp_socket() as sender:
            if twice:
                accepted, drops, _ = _deliver(server, sender, genuine.data + genuine.data)
                assert len(accepted) == 1 and drops == Counter({DropReason.REPLAYED.value: 1})
            else:
                accepted, drops, _ = _deliver(server, sender, genuine.data)
                assert len(accepted) == 1 and not drops
                accepted, drops, _ = _deliver(server, sender, genuine.data)
                assert not accepted and drops == Counter({DropReason.REPLAYED.value: 1})
        assert server.counters.rx_packets == 1
    finally:
        server.close()


@FUZZ
@given(datagrams=st.lists(hostile_bytes().filter(lambda data: len(data) <= MAX_DATAGRAM_BYTES), min_size=1,
                          max_size=4),
       follow_up=st.sampled_from(SERVER_POOLS["fresh_other_stream"]))
def test_hostile_datagrams_are_counted_never_accepted_unless_whole_and_poison_nothing(
        datagrams: list[bytes], follow_up: Frame) -> None:
    genuine = {frame.data for frame in SIGNED_GENUINE}
    server = _server(KEY)
    try:
        with _udp_socket() as sender:
            for data in datagrams:
                before = _counted(server.counters)
                accepted, drops, _ = _deliver(server, sender, data)
                assert _counted(server.counters) > before        # every datagram ends in a counter
                for message in accepted:                         # only whole genuine frames it holds
                    frame = bytes(message.get_msgbuf())
                    assert frame in genuine and frame in data
                if not data or data[0] != mavlink.PROTOCOL_MARKER_V2:
                    assert not accepted and drops == Counter({DropReason.MALFORMED.value: 1})
            # the follow-up's stream is one the hostile datagrams may have used: it is accepted only if
            # no frame of that stream with a later or equal timestamp was accepted before
            stream_used = any(frame.data in data and frame.link_id == follow_up.link_id
                              and frame.timestamp >= follow_up.timestamp   # type: ignore[operator]
                              for data in datagrams for frame in SIGNED_GENUINE)
            accepted, drops, _ = _deliver(server, sender, follow_up.data)
            if not stream_used:
                assert len(accepted) == 1 and not drops
                accepted, drops, _ = _deliver(server, sender, follow_up.data)
                assert not accepted and drops == Counter({DropReason.REPLAYED.value: 1})
    finally:
        server.close()


@FUZZ
@given(datagrams=st.lists(st.one_of(hostile_bytes(), st.sampled_from(
    [frame.data for pool in CLIENT_POOLS.values() for frame in pool])).filter(
        lambda data: len(data) <= MAX_DATAGRAM_BYTES), min_size=1, max_size=4),
       key=st.sampled_from([KEY, None]))
def test_a_client_counts_anything_not_from_its_server_as_one_foreign(datagrams: list[bytes],
                                                                   key: bytes | None) -> None:
    with _udp_socket() as server_socket, _udp_socket() as attacker:
        client = _client(server_socket.getsockname()[1], key)
        try:
            for data in datagrams:
                accepted, drops, _ = _deliver(client, attacker, data)
                assert not accepted and drops == Counter({DropReason.FOREIGN.value: 1})
            genuine = CLIENT_POOLS["fresh"][0] if key is not None else CLIENT_POOLS["unsigned"][0]
            accepted, drops, _ = _deliver(client, server_socket, genuine.data)   # its server is still heard
            assert len(accepted) == 1 and not drops
        finally:
            client.close()


@FUZZ
@given(datagrams=st.lists(st.one_of(hostile_bytes(), st.sampled_from(
    [frame.data for pool in SERVER_POOLS.values() for frame in pool])).filter(
        lambda data: len(data) <= MAX_DATAGRAM_BYTES), min_size=1, max_size=4))
def test_an_unsigned_server_counts_anything_not_from_its_first_peer_as_one_foreign(datagrams: list[bytes]) -> None:
    server = _server(None)
    try:
        with _udp_socket() as peer, _udp_socket() as attacker:
            first = SERVER_POOLS["unsigned"][0].data
            accepted, drops, _ = _deliver(server, peer, first)
            assert len(accepted) == 1 and not drops
            for data in datagrams:
                accepted, drops, _ = _deliver(server, attacker, data)
                assert not accepted and drops == Counter({DropReason.FOREIGN.value: 1})
            accepted, drops, _ = _deliver(server, peer, SERVER_POOLS["unsigned"][1].data)
            assert len(accepted) == 1 and not drops
    finally:
        server.close()
