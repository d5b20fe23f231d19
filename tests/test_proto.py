"""proto/: the generated code matches its sources; the contracts (topics, limits, link) hold."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from google.protobuf.descriptor_pb2 import FieldDescriptorProto, FileDescriptorSet
from pymavlink.generator import mavparse

from proto import generate
from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.mavlink_link import (
    ENV_SIGNING_KEY,
    FSW_COMPONENT_ID,
    FSW_SIGNING_LINK_ID,
    SIMULATOR_COMPONENT_ID,
    SigningKeyError,
    actuator_controls,
    new_link,
    plant_inputs,
    signing_key_from_env,
)
from proto.schemas import file_descriptor_set
from proto.topics import ALL_KEYS, COMMAND_KEY, STATUS_KEY, TOPICS
from sitl.bench.attack_frames import FrameCapture

REPO = Path(__file__).resolve().parents[1]
CUSTOM_MESSAGE_IDS = range(41000, 41010)


# --- generated code vs sources ---------------------------------------------------------------------

def test_generated_files_are_byte_for_byte_what_the_generators_produce() -> None:
    recorded = json.loads((generate.GENERATED_DIR / generate.GENERATOR_VERSIONS_NAME).read_text())
    installed = generate.generator_versions()
    if recorded != installed:
        pytest.skip(f"generators changed (committed with {recorded}, installed {installed}): "
                    "run python -m proto.generate; the structural tests below still check the contract")
    assert generate.differing_files() == []


@pytest.mark.sitl   # starts a process
def test_generate_check_command_passes() -> None:
    result = subprocess.run([sys.executable, "-m", "proto.generate", "--check"], cwd=REPO, capture_output=True,
                            text=True, timeout=120)
    recorded = json.loads((generate.GENERATED_DIR / generate.GENERATOR_VERSIONS_NAME).read_text())
    if recorded != generate.generator_versions():
        assert result.returncode == 1 and "generators.json" in result.stderr
    else:
        assert result.returncode == 0, result.stderr


def _dialect_messages() -> dict[int, mavparse.MAVType]:
    """Every message of vfa.xml and its includes, parsed by pymavlink's own parser."""
    messages: dict[int, mavparse.MAVType] = {}
    pending = ["vfa.xml"]
    seen: set[str] = set()
    while pending:
        name = pending.pop()
        if name in seen:
            continue
        seen.add(name)
        document = mavparse.MAVXML(str(REPO / "proto" / name), mavparse.PROTOCOL_2_0)
        pending.extend(document.include)
        for message in document.message:
            assert message.id not in messages, f"message id {message.id} defined twice"
            messages[message.id] = message
    return messages


def test_generated_mavlink_module_matches_the_dialect_xml() -> None:
    messages = _dialect_messages()
    assert set(mavlink.mavlink_map) == set(messages)
    for message_id, source in messages.items():
        generated = mavlink.mavlink_map[message_id]
        assert generated.msgname == source.name
        assert list(generated.fieldnames) == list(source.fieldnames), source.name
        assert generated.crc_extra == source.crc_extra, source.name
        assert list(generated.fieldtypes) == [field.type for field in source.fields], source.name


def test_custom_messages_use_a_free_id_range_and_the_standard_ones_are_there() -> None:
    custom = [m for m in mavlink.mavlink_map.values() if m.msgname.startswith("VFA_")]
    assert {m.msgname for m in custom} == {"VFA_SENSORS", "VFA_SIM_CONFIG"}
    assert all(m.id in CUSTOM_MESSAGE_IDS for m in custom)
    vfa_ids = {m.id for m in mavparse.MAVXML(str(REPO / "proto" / "vfa.xml"), mavparse.PROTOCOL_2_0).message}
    common_ids = {m.id for m in mavparse.MAVXML(str(REPO / "proto" / "common.xml"), mavparse.PROTOCOL_2_0).message}
    assert not vfa_ids & common_ids
    for standard in ("HEARTBEAT", "SYSTEM_TIME", "HIL_ACTUATOR_CONTROLS"):
        assert hasattr(mavlink, f"MAVLINK_MSG_ID_{standard}")


def test_generated_protobuf_module_matches_the_proto_source(tmp_path: Path) -> None:
    from grpc_tools import protoc

    descriptor_path = tmp_path / "vfa.desc"
    exit_code = protoc.main(["grpc_tools.protoc", f"--proto_path={REPO / 'proto'}",
                             f"--descriptor_set_out={descriptor_path}", str(REPO / "proto" / "vfa.proto")])
    assert exit_code == 0
    from_source = FileDescriptorSet.FromString(descriptor_path.read_bytes()).file[0]
    from_module = file_descriptor_set(vfa_pb2.Command).file[0]
    for proto_file in (from_source, from_module):  # json_name is derived, present in one form only
        for message in proto_file.message_type:
            for message_field in message.field:
                message_field.ClearField("json_name")
    assert from_module == from_source


def test_every_telemetry_payload_starts_with_sim_time_and_seq() -> None:
    for message_type in {topic.message_type for topic in TOPICS}:
        fields = message_type.DESCRIPTOR.fields_by_number
        assert fields[1].name == "sim_time_us" and fields[1].type == FieldDescriptorProto.TYPE_UINT64
        assert fields[2].name == "seq" and fields[2].type == FieldDescriptorProto.TYPE_UINT32


def test_control_telemetry_carries_what_issue_5_lists() -> None:
    names = set(vfa_pb2.ControlTelemetry.DESCRIPTOR.fields_by_name)
    assert {"sim_time_us", "seq", "az", "az_cmd", "eta", "eta_cmd", "q", "mode", "failsafe", "e_y", "y_crm",
            "surface_cmd"} <= names


def test_key_expressions_are_unique_and_under_vfa() -> None:
    keys = [topic.key for topic in TOPICS]
    assert len(keys) == len(set(keys))
    assert all(key.startswith("vfa/") for key in [*keys, COMMAND_KEY, STATUS_KEY])
    assert ALL_KEYS == "vfa/**"


# --- MAVLink link conventions ------------------------------------------------------------------------

def test_sensor_sample_and_actuator_answer_round_trip_signed() -> None:
    key = bytes(range(32))
    simulator_out, fsw_out = FrameCapture(), FrameCapture()
    simulator = new_link(simulator_out, SIMULATOR_COMPONENT_ID, key, link_id=2)
    fsw = new_link(fsw_out, FSW_COMPONENT_ID, key, link_id=FSW_SIGNING_LINK_ID)

    simulator.send(mavlink.MAVLink_vfa_sensors_message(1_230_000, 123, 0.01, 0.17, -0.5,
                                                       mavlink.VFA_SENSOR_FLAGS_LOCKSTEP))
    sample = fsw.decode(bytearray(simulator_out.frames[0]))
    assert (sample.get_type(), sample.seq, sample.sim_time_us) == ("VFA_SENSORS", 123, 1_230_000)
    assert sample.get_srcComponent() == SIMULATOR_COMPONENT_ID

    controls = actuator_controls(0.0, 0.01, -0.02, 0.03, 150.0)
    fsw.send(mavlink.MAVLink_hil_actuator_controls_message(sample.sim_time_us, controls,
                                                           mavlink.MAV_MODE_FLAG_HIL_ENABLED,
                                                           mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))
    answer = simulator.decode(bytearray(fsw_out.frames[0]))
    assert answer.time_usec == 1_230_000
    assert plant_inputs(answer.controls) == pytest.approx((0.0, 0.01, -0.02, 0.03, 150.0), rel=1e-6)


def test_signed_link_rejects_unsigned_and_wrongly_signed_packets() -> None:
    receiver = new_link(FrameCapture(), FSW_COMPONENT_ID, bytes(32), link_id=1)
    unsigned_out, wrong_out = FrameCapture(), FrameCapture()
    new_link(unsigned_out, SIMULATOR_COMPONENT_ID).send(mavlink.MAVLink_vfa_sensors_message(0, 0, 0, 0, 0, 0))
    new_link(wrong_out, SIMULATOR_COMPONENT_ID, b"\x01" * 32, 2).send(
        mavlink.MAVLink_vfa_sensors_message(0, 0, 0, 0, 0, 0))
    for packet in (unsigned_out.frames[0], wrong_out.frames[0]):
        with pytest.raises(mavlink.MAVError, match="signature"):
            receiver.decode(bytearray(packet))


def test_signing_key_comes_from_the_environment() -> None:
    assert signing_key_from_env({}) is None
    assert signing_key_from_env({ENV_SIGNING_KEY: "ab" * 32}) == b"\xab" * 32
    with pytest.raises(SigningKeyError, match=ENV_SIGNING_KEY):
        signing_key_from_env({ENV_SIGNING_KEY: "abc"})
    with pytest.raises(SigningKeyError, match=ENV_SIGNING_KEY):
        signing_key_from_env({ENV_SIGNING_KEY: "zz" * 32})
