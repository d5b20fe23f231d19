"""The hand-packed hot messages (``proto.fast_mavlink``) are the generated code's, byte for byte
(issue 11, item 2): VFA_SENSORS (id 41000) and HIL_ACTUATOR_CONTROLS (id 93), signed and unsigned,
over random field values, sequence numbers, ids and signing timestamps; the MAVLink checksum
(CRC-16/MCRF4XX) equals pymavlink's; the fast decoder gives pymavlink's message for every frame it
takes and leaves every other datagram (corrupted, truncated, another message) to pymavlink."""

from __future__ import annotations

import math
import struct
from unittest import mock

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from proto import fast_mavlink, mavlink_link
from proto.generated import vfa_mavlink as mavlink
from sitl.bench.attack_frames import FrameCapture

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
UINT64 = st.integers(0, 2**64 - 1)
FLOAT32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
KEYS = st.one_of(st.none(), st.binary(min_size=32, max_size=32))
SIGNING_TIMESTAMP = st.integers(0, 2**48 - 2)


def _twin_links(key: bytes | None, seq: int, system_id: int, component_id: int, link_id: int,
                timestamp: int) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    """Two identically configured links (``proto.mavlink_link.new_link``), one for each encoder."""
    links = []
    for _ in range(2):
        link = mavlink_link.new_link(FrameCapture(), component_id, key, link_id)
        link.srcSystem, link.seq = system_id, seq
        link.signing.timestamp = timestamp
        links.append(link)
    return links[0], links[1]


def _same_link_state(generated: mavlink.MAVLink, hand: mavlink.MAVLink) -> None:
    assert hand.seq == generated.seq
    assert hand.signing.timestamp == generated.signing.timestamp
    assert hand.total_packets_sent == generated.total_packets_sent
    assert hand.total_bytes_sent == generated.total_bytes_sent


def _parse(frame: bytes) -> list[mavlink.MAVLink_message]:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        return parser.parse_buffer(frame) or []
    except Exception:  # noqa: BLE001 - as proto.mavlink_endpoint._FrameParser: garbage
        return [mavlink.MAVLink_bad_data(bytearray(frame[:64]), "parser error")]


def _field_bytes(message: mavlink.MAVLink_message) -> bytes:
    """The decoded field values as bytes (NaN-safe comparison)."""
    values = []
    for name in message.get_fieldnames():
        value = getattr(message, name)
        values.extend(value if isinstance(value, list) else [value])
    return b"".join(struct.pack("<d", v) if isinstance(v, float) else v.to_bytes(8, "little") for v in values)


def _same_message(decoded: mavlink.MAVLink_message, reference: mavlink.MAVLink_message) -> None:
    assert type(decoded) is type(reference)
    assert _field_bytes(decoded) == _field_bytes(reference)
    assert [type(getattr(decoded, n)) for n in decoded.get_fieldnames()] == \
        [type(getattr(reference, n)) for n in reference.get_fieldnames()]
    assert decoded.get_msgbuf() == reference.get_msgbuf() and type(decoded.get_msgbuf()) is bytearray
    assert decoded.get_payload() == reference.get_payload()
    assert decoded.get_crc() == reference.get_crc()
    assert vars(decoded.get_header()) == vars(reference.get_header())
    assert decoded.get_signed() == reference.get_signed() and decoded.get_link_id() == reference.get_link_id()


# -- the checksum ----------------------------------------------------------------------------------

@FUZZ
@given(data=st.binary(max_size=300), start=st.integers(0, 0xFFFF))
def test_the_checksum_is_pymavlinks_crc_mcrf4xx(data: bytes, start: int) -> None:
    reference = mavlink._x25crc_slow()
    reference.crc = start
    reference.accumulate(data)
    assert fast_mavlink.crc_mcrf4xx(data, start) == reference.crc


def test_the_checksum_of_the_standard_check_string() -> None:
    assert fast_mavlink.crc_mcrf4xx(b"123456789") == 0x6F91   # CRC-16/MCRF4XX check value


# -- encoding --------------------------------------------------------------------------------------

@FUZZ
@given(sim_time_us=UINT64, seq=st.integers(0, 2**32 - 1), q=FLOAT32, eta=FLOAT32, az=FLOAT32,
       flags=st.integers(0, 255), key=KEYS, link_seq=st.integers(0, 255), system_id=st.integers(0, 255),
       component_id=st.integers(0, 255), link_id=st.integers(0, 255), timestamp=SIGNING_TIMESTAMP,
       clock=SIGNING_TIMESTAMP)
def test_vfa_sensors_frames_are_the_generated_codes(sim_time_us: int, seq: int, q: float, eta: float, az: float,
                                                    flags: int, key: bytes | None, link_seq: int, system_id: int,
                                                    component_id: int, link_id: int, timestamp: int,
                                                    clock: int) -> None:
    generated, hand = _twin_links(key, link_seq, system_id, component_id, link_id, timestamp)
    with mock.patch.object(mavlink_link, "signing_timestamp_now", return_value=clock):
        for _ in range(2):   # the second frame: the sequence number and signing timestamp moved on
            generated.vfa_sensors_send(sim_time_us, seq, q, eta, az, flags)
            fast_mavlink.send_vfa_sensors(hand, sim_time_us, seq, q, eta, az, flags)
    assert hand.file.frames == generated.file.frames
    _same_link_state(generated, hand)


@FUZZ
@given(time_usec=UINT64, controls=st.lists(FLOAT32, min_size=16, max_size=16), mode=st.integers(0, 255),
       flags=UINT64, key=KEYS, link_seq=st.integers(0, 255), system_id=st.integers(0, 255),
       component_id=st.integers(0, 255), link_id=st.integers(0, 255), timestamp=SIGNING_TIMESTAMP,
       clock=SIGNING_TIMESTAMP)
def test_hil_actuator_controls_frames_are_the_generated_codes(time_usec: int, controls: list[float], mode: int,
                                                              flags: int, key: bytes | None, link_seq: int,
                                                              system_id: int, component_id: int, link_id: int,
                                                              timestamp: int, clock: int) -> None:
    generated, hand = _twin_links(key, link_seq, system_id, component_id, link_id, timestamp)
    with mock.patch.object(mavlink_link, "signing_timestamp_now", return_value=clock):
        for _ in range(2):
            generated.hil_actuator_controls_send(time_usec, controls, mode, flags)
            fast_mavlink.send_hil_actuator_controls(hand, time_usec, controls, mode, flags)
    assert hand.file.frames == generated.file.frames
    _same_link_state(generated, hand)


@FUZZ
@given(surfaces=st.lists(st.floats(-1e3, 1e3, width=32), min_size=5, max_size=5), key=KEYS,
       time_usec=st.integers(0, 10**10), trailing_zeros=st.booleans())
def test_the_five_plant_inputs_pack_as_the_sixteen_controls(surfaces: list[float], key: bytes | None,
                                                            time_usec: int, trailing_zeros: bool) -> None:
    """What the flight software sends: the five plant inputs, the other 11 controls zero (MAVLink 2
    truncates the zeros; with mode 0 and the last inputs zero, down to fewer bytes)."""
    if trailing_zeros:
        surfaces[3:] = [0.0, 0.0]
    mode = 0 if trailing_zeros else mavlink.MAV_MODE_FLAG_HIL_ENABLED
    generated, hand = _twin_links(key, 7, mavlink_link.VEHICLE_SYSTEM_ID, mavlink_link.FSW_COMPONENT_ID,
                                  mavlink_link.FSW_SIGNING_LINK_ID, 5)
    with mock.patch.object(mavlink_link, "signing_timestamp_now", return_value=1_000_000):
        generated.send(generated.hil_actuator_controls_encode(
            time_usec, mavlink_link.actuator_controls(*surfaces), mode, mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))
        fast_mavlink.send_hil_actuator_controls(hand, time_usec, surfaces, mode,
                                                mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)
    assert hand.file.frames == generated.file.frames
    _same_link_state(generated, hand)


def test_a_signed_frame_carries_the_wall_clock_timestamp_then_counts_up() -> None:
    link = mavlink_link.new_link(FrameCapture(), mavlink_link.SIMULATOR_COMPONENT_ID, bytes(32),
                                 mavlink_link.SIMULATOR_SIGNING_LINK_ID)
    with mock.patch.object(mavlink_link, "signing_timestamp_now", return_value=1_000):
        link.signing.timestamp = 10
        fast_mavlink.send_vfa_sensors(link, 0, 0, 0.0, 0.0, 0.0, 0)
        fast_mavlink.send_vfa_sensors(link, 0, 0, 0.0, 0.0, 0.0, 0)
    stamps = [int.from_bytes(frame[-12:-6], "little") for frame in link.file.frames]
    assert stamps == [1_000, 1_001] and link.signing.timestamp == 1_002
    assert all(frame[-13] == mavlink_link.SIMULATOR_SIGNING_LINK_ID for frame in link.file.frames)


# -- decoding --------------------------------------------------------------------------------------

@st.composite
def hot_frames(draw: st.DrawFn) -> bytes:
    """A frame of VFA_SENSORS or HIL_ACTUATOR_CONTROLS as the generated code packs it."""
    link = mavlink_link.new_link(FrameCapture(), draw(st.integers(0, 255)), draw(KEYS), draw(st.integers(0, 255)))
    link.srcSystem, link.seq = draw(st.integers(0, 255)), draw(st.integers(0, 255))
    if draw(st.booleans()):
        link.vfa_sensors_send(draw(UINT64), draw(st.integers(0, 2**32 - 1)), draw(FLOAT32), draw(FLOAT32),
                              draw(FLOAT32), draw(st.integers(0, 255)))
    else:
        link.hil_actuator_controls_send(draw(UINT64), draw(st.lists(FLOAT32, min_size=16, max_size=16)),
                                        draw(st.integers(0, 255)), draw(UINT64))
    return link.file.frames[0]


@FUZZ
@given(frame=hot_frames())
def test_a_hot_frame_decodes_to_pymavlinks_message(frame: bytes) -> None:
    decoded = fast_mavlink.decode_frame(frame)
    (reference,) = _parse(frame)
    assert decoded is not None
    _same_message(decoded, reference)


@FUZZ
@given(frame=hot_frames(), data=st.data())
def test_a_damaged_frame_is_left_to_pymavlink_or_decodes_as_pymavlink_does(frame: bytes, data: st.DataObject) -> None:
    """Flipped bytes, truncation, extra bytes, a second frame: the fast decoder either refuses the
    datagram (pymavlink then parses it as before: bad CRC, length, ...) or gives pymavlink's only message."""
    damaged = bytearray(frame)
    damage = data.draw(st.sampled_from(("flip", "truncate", "extend", "twice")))
    if damage == "flip":
        for _ in range(data.draw(st.integers(1, 3))):
            damaged[data.draw(st.integers(0, len(damaged) - 1))] ^= data.draw(st.integers(1, 255))
    elif damage == "truncate":
        del damaged[data.draw(st.integers(0, len(damaged) - 1)):]
    elif damage == "extend":
        damaged += data.draw(st.binary(min_size=1, max_size=20))
    else:
        damaged += frame
    decoded = fast_mavlink.decode_frame(bytes(damaged))
    if decoded is not None:
        parsed = _parse(bytes(damaged))
        assert len(parsed) == 1
        _same_message(decoded, parsed[0])


@FUZZ
@given(data=st.binary(max_size=120))
def test_arbitrary_bytes_are_refused_or_decoded_as_pymavlink_does(data: bytes) -> None:
    decoded = fast_mavlink.decode_frame(data)
    if decoded is not None:
        parsed = _parse(data)
        assert len(parsed) == 1
        _same_message(decoded, parsed[0])


def test_other_messages_are_left_to_pymavlink() -> None:
    link = mavlink_link.new_link(FrameCapture(), mavlink_link.FSW_COMPONENT_ID, bytes(32), 1)
    link.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE)
    link.system_time_send(1, 2)
    assert [fast_mavlink.decode_frame(frame) for frame in link.file.frames] == [None, None]
    link.vfa_sensors_send(1, 2, 0.5, math.pi, -1.0, 3)
    message = fast_mavlink.decode_frame(link.file.frames[-1])
    assert message is not None and message.get_type() == "VFA_SENSORS"
    assert (message.sim_time_us, message.seq, message.flags) == (1, 2, 3)
