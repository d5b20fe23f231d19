"""fsw/commands.py: command validation and the command server over a real Zenoh session."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import pytest

from fsw.commands import AcceptedCommand, CommandServer, validate_command
from ground.command_client import query_status, send_command
from proto.channels import CommandLimits
from proto.generated import vfa_pb2
from proto.topics import COMMAND_ACK_KEY
from proto.zenoh_session import free_loopback_port, open_session, peer_settings


def _command(channel: str, value: float | None = None, **fields: object) -> vfa_pb2.Command:
    command = vfa_pb2.Command(channel=channel, **fields)
    if value is not None:
        command.value = value
    return command


@pytest.mark.parametrize(
    ("command", "expected"),
    [
        (_command("az", -1.0), ("az", -1.0)),
        (_command("az", 2.5), ("az", 2.5)),
        (_command("eta", math.radians(8.0)), ("eta", math.radians(8.0))),
        (_command("mode", mode="rd2"), ("mode", "rd2")),
        (_command("adaptation", adaptation="freeze"), ("adaptation", "freeze")),
        (_command("eta_rate", math.radians(0.5)), ("eta_rate", math.radians(0.5))),
    ],
)
def test_valid_commands_are_accepted(command: vfa_pb2.Command, expected: tuple[object, ...]) -> None:
    outcome = validate_command(command.SerializeToString())
    assert isinstance(outcome, AcceptedCommand)
    assert (outcome.channel, outcome.value) == expected


@pytest.mark.parametrize(
    ("payload", "reason_start"),
    [
        (_command("az", float("nan")), "value: A_z command nan"),
        (_command("az", float("inf")), "value: A_z command inf"),
        (_command("az", 3.0), "value: A_z command 3 ft/s^2 outside [-2.5, 2.5]"),
        (_command("az"), "value: channel az needs a value"),
        (_command("eta", math.radians(20.0)), "value: eta command 0.349066 rad (20 deg) outside [8, 14] deg"),
        (_command("eta", 10.0), "value: eta command 10 rad"),  # degrees sent where rad is expected
        (_command("pitch", 1.0), "channel: unknown channel 'pitch'"),
        (_command("", 1.0), "channel: unknown channel ''"),
        (_command(""), "payload: empty"),  # an all-default Command serializes to nothing
        (_command("mode", mode="rd3"), "mode: unknown controller mode 'rd3'"),
        (_command("mode", 2.0, mode="rd2"), "value: not used by channel mode, got 2"),
        (_command("az", 1.0, mode="rd2"), "mode: not used by channel az"),
        (_command("adaptation", adaptation="stop"), "adaptation: unknown action 'stop'"),
        (b"", "payload: empty"),
        (b"\xff\xff\xff", "payload: not a vfa.Command"),
        (vfa_pb2.Status(sim_time_us=7, seq=3), "payload: not a vfa.Command"),  # wrong message type
    ],
)
def test_bad_commands_are_rejected_naming_the_field_and_value(payload: object, reason_start: str) -> None:
    data = payload if isinstance(payload, bytes) else payload.SerializeToString()  # type: ignore[attr-defined]
    outcome = validate_command(data)
    assert isinstance(outcome, vfa_pb2.CommandAck)
    assert not outcome.accepted
    assert outcome.reason.startswith(reason_start), outcome.reason


def test_limits_are_configurable() -> None:
    narrow = CommandLimits({"az": (-1.0, 1.0)})
    assert isinstance(validate_command(_command("az", 2.0), narrow), vfa_pb2.CommandAck)
    assert isinstance(validate_command(_command("az", 2.0)), AcceptedCommand)


class _FakeClock:
    """The control loop's next-step time, read by the server on a Zenoh thread."""

    def __init__(self) -> None:
        self.next_step_us = 1_000_000

    def __call__(self) -> int:
        return self.next_step_us


@pytest.fixture
def server_and_client() -> Iterator[tuple[CommandServer, object, _FakeClock]]:
    port = free_loopback_port()
    clock = _FakeClock()
    with open_session(peer_settings(listen_ports=[port])) as server_session, \
            open_session(peer_settings(connect_ports=[port])) as client_session:
        status = vfa_pb2.Status(sim_time_us=990_000, mode=vfa_pb2.CONTROLLER_MODE_RD2, rate_hz=100.0)
        server = CommandServer(server_session, next_step_sim_time_us=clock, status=lambda: status, max_pending=3,
                               extra_check=lambda c: "mode: rd1 not in this gain table" if c.value == "rd1" else None)
        yield server, client_session, clock
        server.close()


def test_server_acknowledges_with_the_effective_time_and_hands_commands_to_the_loop(server_and_client) -> None:
    server, client, clock = server_and_client
    ack = send_command(client, _command("az", -1.0), timeout_s=5)
    assert ack.accepted and ack.command_id == 1 and ack.effective_sim_time_us == 1_000_000
    later = send_command(client, _command("eta", math.radians(10.0), apply_at_sim_time_us=2_000_000), timeout_s=5)
    assert later.accepted and later.effective_sim_time_us == 2_000_000
    rejected = send_command(client, _command("az", 9.0), timeout_s=5)
    assert not rejected.accepted and rejected.command_id == 0 and "9 ft/s^2" in rejected.reason
    assert not send_command(client, _command("mode", mode="rd1"), timeout_s=5).accepted  # extra_check

    due_now = server.take_due(1_000_000)
    assert [(c.channel, c.value) for c in due_now] == [("az", -1.0)]
    assert server.take_due(1_990_000) == []
    due_later = server.take_due(2_000_000)
    assert [c.command_id for c in due_later] == [2]
    assert server.accepted_count == 2 and server.rejected_count == 2


def test_server_rejects_when_the_loop_does_not_drain_and_never_blocks(server_and_client) -> None:
    server, client, _clock = server_and_client
    acks = [send_command(client, _command("az", 0.5), timeout_s=5) for _ in range(4)]
    assert [ack.accepted for ack in acks] == [True, True, True, False]
    assert acks[-1].reason.startswith("queue:")
    started = time.monotonic()
    assert len(server.drain()) == 3
    assert server.drain() == []
    assert time.monotonic() - started < 0.1


def test_status_query_is_answered_from_the_callback(server_and_client) -> None:
    server, client, _clock = server_and_client
    send_command(client, _command("az", 1.0), timeout_s=5)
    status = query_status(client, timeout_s=5)
    assert status.process == "vfa-fsw" and status.mode == vfa_pb2.CONTROLLER_MODE_RD2
    assert status.commands_accepted == 1 and status.pending_commands == 1


def test_every_acknowledgement_is_published_for_the_log(server_and_client) -> None:
    server, client, _clock = server_and_client
    published: list[vfa_pb2.CommandAck] = []
    two = threading.Event()

    def on_ack(sample: object) -> None:
        published.append(vfa_pb2.CommandAck.FromString(sample.payload.to_bytes()))  # type: ignore[attr-defined]
        if len(published) == 2:
            two.set()

    subscriber = client.declare_subscriber(COMMAND_ACK_KEY, on_ack)
    time.sleep(0.2)  # let the subscription reach the server's publisher
    send_command(client, _command("az", 1.0), timeout_s=5)
    send_command(client, _command("az", float("nan")), timeout_s=5)
    assert two.wait(5)
    subscriber.undeclare()
    assert [ack.accepted for ack in published] == [True, False]
    assert [ack.seq for ack in published] == [0, 1]
    assert all(ack.sim_time_us == 1_000_000 for ack in published)
