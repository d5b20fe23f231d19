"""fsw/command_queue.py, fsw/command_server.py: command validation and the command server over a real Zenoh session."""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Iterator

import pytest

from fsw.command_queue import DEFAULT_MAX_PENDING, AcceptedCommand, validate_command
from fsw.command_server import CommandServer
from ground.command_client import cancel_pending, query_pending, query_status, send_command
from proto.channels import CommandLimits
from proto.generated import vfa_pb2
from proto.topics import COMMAND_ACK_KEY, COMMAND_CANCEL_KEY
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


# --- bounds (project issue 10): total pending, horizon, order, counters; no Zenoh needed ------------


def _offline_server(clock: _FakeClock | None = None, **options: object) -> CommandServer:
    """A server without a Zenoh session: commands come in through ``handle_command_payload``."""
    return CommandServer(None, next_step_sim_time_us=clock or _FakeClock(), **options)  # type: ignore[arg-type]


def _payload(channel: str, value: float | None = None, **fields: object) -> bytes:
    return _command(channel, value, **fields).SerializeToString()


def test_the_bound_counts_future_commands_and_rejects_the_next_one_whole() -> None:
    server = _offline_server(max_pending=4)
    far = [server.handle_command_payload(_payload("az", 0.5, apply_at_sim_time_us=500_000_000 + i))
           for i in range(4)]
    assert all(ack.accepted for ack in far) and [ack.command_id for ack in far] == [1, 2, 3, 4]
    assert server.take_due(1_000_000) == []          # the loop ran: they stay pending, still counted
    refused = server.handle_command_payload(_payload("az", -1.0, apply_at_sim_time_us=600_000_000))
    assert not refused.accepted and refused.command_id == 0
    assert refused.reason.startswith("queue: 4 commands already pending (the limit, future ones included")
    assert refused.command.channel == "az" and refused.command.value == -1.0   # the echo names the command
    assert server.pending_count == 4
    counters = server.counters()
    assert counters["accepted"] == 4 and counters["rejected"] == 1 and counters["rejected_queue_full"] == 1
    assert counters["rejected_by_field"] == {"queue": 1} and counters["peak_pending"] == 4
    assert all(command.value == 0.5 for command in server.drain())   # the refused one never got in
    again = server.handle_command_payload(_payload("az", -1.0))
    assert again.accepted and again.command_id == 5                  # a rejection uses no command id


def test_a_time_beyond_the_horizon_is_rejected_naming_the_field_the_value_and_the_horizon() -> None:
    clock = _FakeClock()   # next step at 1 s
    server = _offline_server(clock, schedule_horizon_us=10_000_000)
    at_horizon = server.handle_command_payload(_payload("az", 1.0, apply_at_sim_time_us=11_000_000))
    assert at_horizon.accepted and at_horizon.effective_sim_time_us == 11_000_000
    beyond = server.handle_command_payload(_payload("az", 1.0, apply_at_sim_time_us=11_000_001))
    assert not beyond.accepted
    assert beyond.reason == ("apply_at_sim_time_us: 11000001 us (11 s) is more than the horizon of 10 s after "
                             "the next control step at 1000000 us (1 s)")
    garbage = server.handle_command_payload(_payload("mode", mode="rd2", apply_at_sim_time_us=2**64 - 1))
    assert not garbage.accepted and garbage.reason.startswith("apply_at_sim_time_us: 18446744073709551615 us")
    assert server.pending_count == 1 and server.rejected_beyond_horizon_count == 2
    assert server.rejected_by_field == {"apply_at_sim_time_us": 2} and server.rejected_queue_full_count == 0
    clock.next_step_us = 2_000_000   # the horizon moves with the next step
    assert server.handle_command_payload(_payload("az", 1.0, apply_at_sim_time_us=11_000_001)).accepted


def test_due_commands_come_in_time_order_and_one_step_keeps_the_acceptance_order() -> None:
    clock = _FakeClock()
    server = _offline_server(clock)
    sent = [("az", 1.0, 3_000_000), ("az", -1.0, 2_000_000), ("eta_rate", 0.01, 2_000_000),
            ("az", 0.5, 0), ("az", 0.25, 500_000)]   # 0 and a past time: the next step (1 s)
    acks = [server.handle_command_payload(_payload(channel, value, apply_at_sim_time_us=at))
            for channel, value, at in sent]
    assert [ack.effective_sim_time_us for ack in acks] == [3_000_000, 2_000_000, 2_000_000, 1_000_000, 1_000_000]
    assert [c.command_id for c in server.take_due(1_000_000)] == [4, 5]
    assert server.take_due(1_990_000) == []
    assert [c.command_id for c in server.take_due(5_000_000)] == [2, 3, 1]   # 2 s (ids 2, 3), then 3 s
    assert server.pending_count == 0 and server.take_due(10_000_000) == []


def test_a_command_acknowledged_while_the_loop_is_in_a_step_is_applied_when_the_ack_says() -> None:
    """The compose smoke flight found this: the loop takes step t's commands, then (later in the
    same step) moves its next-step time on to t + period. A command arriving in between read the
    old next-step time, t, and was acknowledged for t, but t's commands were already taken: it was
    applied at t + period. The server now never acknowledges a step the loop has already taken."""
    clock = _FakeClock()   # next step 1 s: the loop has not moved it on yet
    server = _offline_server(clock)
    assert server.take_due(1_000_000, next_step_us=1_010_000) == []   # the loop is inside step 1 s
    ack = server.handle_command_payload(_payload("az", -1.0))
    assert ack.accepted and ack.effective_sim_time_us == 1_010_000 and ack.sim_time_us == 1_010_000, ack
    later = server.handle_command_payload(_payload("az", 1.0, apply_at_sim_time_us=1_500_000))
    assert later.effective_sim_time_us == 1_500_000   # a later time is kept as asked
    clock.next_step_us = 1_010_000
    assert [c.command_id for c in server.take_due(1_010_000, next_step_us=1_020_000)] == [ack.command_id]
    # without the next step's time the floor is the step just taken plus 1 us: never the step itself
    assert server.take_due(1_020_000) == []
    clock.next_step_us = 1_020_000   # stale
    assert server.handle_command_payload(_payload("az", 0.5)).effective_sim_time_us == 1_020_001


def test_drain_hands_out_everything_in_acceptance_order() -> None:
    server = _offline_server()
    for at in (9_000_000, 2_000_000, 5_000_000):
        assert server.handle_command_payload(_payload("az", 1.0, apply_at_sim_time_us=at)).accepted
    assert [c.command_id for c in server.drain()] == [1, 2, 3]
    assert server.pending_count == 0


def test_every_shipped_scenario_fits_whole_when_queued_at_t0() -> None:
    from pathlib import Path

    from ground.play import scenario_commands
    from proto.scenario import load_scenario

    scenarios = sorted(p for p in (Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml")
                       if not p.name.startswith("campaign-"))       # campaign files (docs/campaigns.md)
    assert scenarios
    clock = _FakeClock()
    clock.next_step_us = 0   # before the run starts, as sitl.bench.processes.start_with_scenario_commands
    server = _offline_server(clock)
    for path in scenarios:
        for command in scenario_commands(load_scenario(path), origin="test"):
            ack = server.handle_command_payload(command.SerializeToString())
            assert ack.accepted, f"{path.name}: {ack.reason}"
    assert server.rejected_count == 0 and server.pending_count <= server.max_pending


def test_the_default_horizon_admits_the_longest_scenario_the_loader_accepts() -> None:
    from fsw.command_queue import DEFAULT_SCHEDULE_HORIZON_US
    from proto.scenario import ScenarioError, parse_scenario

    def scenario(duration_s: float) -> dict[str, object]:
        return {"scenario": {"duration_s": duration_s}, "trim": {"eta_deg": 10.0},
                "commands": [{"time_s": duration_s, "az": 1.0}]}

    longest = parse_scenario(scenario(86_400.0))
    with pytest.raises(ScenarioError, match="duration_s"):
        parse_scenario(scenario(86_400.001))
    assert longest.commands[-1].time_s * 1e6 <= DEFAULT_SCHEDULE_HORIZON_US
    clock = _FakeClock()
    clock.next_step_us = 0
    ack = _offline_server(clock).handle_command_payload(
        _payload("az", 1.0, apply_at_sim_time_us=int(longest.commands[-1].time_s * 1e6)))
    assert ack.accepted, ack.reason


def test_rejections_are_counted_by_the_field_they_name_and_never_queued() -> None:
    server = _offline_server(extra_check=lambda c: "mode: rd1 not in this gain table" if c.value == "rd1" else None)
    for payload in (_payload("az", float("nan")), _payload("pitch", 1.0), b"\xff\xff",
                    _payload("mode", mode="rd1"), _payload("mode", mode="rd9")):
        assert not server.handle_command_payload(payload).accepted
    assert server.rejected_by_field == {"value": 1, "channel": 1, "payload": 1, "mode": 2}
    assert server.rejected_count == 5 and server.accepted_count == 0 and server.pending_count == 0


def test_a_failing_extra_check_or_clock_is_a_rejection_not_an_exception() -> None:
    def broken_check(command: AcceptedCommand) -> str | None:
        raise RuntimeError("gain table gone")

    server = _offline_server(extra_check=broken_check)
    ack = server.handle_command_payload(_payload("az", 1.0))
    assert not ack.accepted and ack.reason == "server: internal error (RuntimeError: gain table gone)"

    def no_clock() -> int:
        raise ValueError("loop not started")

    clockless = CommandServer(None, next_step_sim_time_us=no_clock)
    ack = clockless.handle_command_payload(_payload("az", 1.0))
    assert not ack.accepted and ack.reason.startswith("server: simulation time unavailable")
    assert server.pending_count == clockless.pending_count == 0


def test_status_reports_the_pending_future_commands() -> None:
    server = _offline_server(status=lambda: vfa_pb2.Status(sim_time_us=1))
    server.handle_command_payload(_payload("az", 1.0, apply_at_sim_time_us=60_000_000))
    server.take_due(1_000_000)
    status = server.status_snapshot()
    assert status.pending_commands == 1 and status.commands_accepted == 1 and status.process == "vfa-fsw"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"max_pending": 0}, "max_pending: expected an integer of at least 1, got 0"),
        ({"max_pending": 2.5}, "max_pending: expected an integer of at least 1, got 2.5"),
        ({"schedule_horizon_us": -1}, "schedule_horizon_us: expected an integer of at least 0, got -1"),
    ],
)
def test_bad_bounds_are_refused_naming_the_argument(options: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        _offline_server(**options)


def test_the_flood_benchmark_runs_small_and_counts_the_flood() -> None:
    from sitl.bench.commands import main, run_benchmark

    result = run_benchmark(commands=1_000, steps=200, max_pending=64)
    assert result["accepted"] == 64 and result["rejected"] == 936
    assert result["rejected_beyond_horizon"] == 250 and result["rejected_queue_full"] == 686
    assert result["pending_after_flood"] == 64 and result["all_due_at_once"]["commands"] == 64
    assert result["take_due_us"]["queue_full"]["samples"] == 200
    assert main(["--commands", "0"]) == 2


# --- pending commands and cancelling (issue 25, item 4) -------------------------------------------------

FAR_US = 80_000 * 1_000_000   # 80,000 s ahead: the flood, 22 hours of a blocked queue


def _fill(server: CommandServer, count: int, at_us: int = FAR_US) -> list[vfa_pb2.CommandAck]:
    return [server.handle_command_payload(_payload("az", 0.5, apply_at_sim_time_us=at_us + i, origin="flood"))
            for i in range(count)]


def _cancel(server: CommandServer, **fields: object) -> vfa_pb2.CancelReply:
    return server.handle_cancel_payload(vfa_pb2.CancelRequest(origin="test", **fields).SerializeToString())


def test_a_full_queue_is_refused_naming_how_to_clear_it_and_the_hint_reaches_the_gcs_whole() -> None:
    from fsw.gcs import STATUSTEXT_CHARS, STATUSTEXT_MAX_CHUNKS

    server = _offline_server()
    acks = _fill(server, DEFAULT_MAX_PENDING + 4)   # the issue: 260 commands 80,000 s ahead
    assert sum(ack.accepted for ack in acks) == DEFAULT_MAX_PENDING == 256
    refused = acks[-1]
    assert not refused.accepted
    assert refused.reason == ("queue: 256 commands already pending (the limit, future ones included; the next is "
                              "due at sim t=80000 s): `vfa-ground pending` lists them, `vfa-ground cancel ID` or "
                              "`vfa-ground cancel --all` removes them")
    # the ground station's STATUSTEXT carries "PARAM_SET NAME VALUE rejected: <reason>" (fsw/gcs.py), cut
    # at 299 characters: the hint must survive the longest parameter name and a late, odd time
    late = _offline_server(max_pending=1)
    late.handle_command_payload(_payload("az", 0.5, apply_at_sim_time_us=86_400_999_999))
    worst = late.handle_command_payload(_payload("az", 0.5)).reason
    assert len(f"PARAM_SET ETA_CMD_DEG 10.5 rejected: {worst}") < STATUSTEXT_CHARS * STATUSTEXT_MAX_CHUNKS - 1
    assert worst.endswith("`vfa-ground cancel --all` removes them") and "sim t=86400.999999 s" in worst


def test_pending_lists_every_command_in_application_order_with_its_id_time_value_and_origin() -> None:
    server = _offline_server(max_pending=8)
    server.handle_command_payload(_payload("az", -1.0, apply_at_sim_time_us=9_000_000, origin="ground-a"))
    server.handle_command_payload(_payload("eta", math.radians(10.0), apply_at_sim_time_us=2_000_000,
                                           origin="ground-b"))
    server.handle_command_payload(_payload("mode", mode="rd1", origin="gcs"))   # the next step: 1 s
    pending = server.pending_snapshot()
    assert [(c.command_id, c.effective_sim_time_us) for c in pending.commands] == [
        (3, 1_000_000), (2, 2_000_000), (1, 9_000_000)]
    mode, eta, az = pending.commands
    assert (mode.command.channel, mode.command.mode, mode.command.origin) == ("mode", "rd1", "gcs")
    assert eta.command.value == pytest.approx(math.radians(10.0)) and eta.command.apply_at_sim_time_us == 2_000_000
    assert (az.command.channel, az.command.value, az.command.origin) == ("az", -1.0, "ground-a")
    assert pending.max_pending == 8 and pending.sim_time_us == 1_000_000 and pending.seq == 0
    assert server.pending_snapshot().seq == 1   # replies are numbered
    assert [c.command_id for c in server.pending_commands()] == [3, 2, 1]
    assert server.pending_count == 3            # listing removes nothing


def test_cancel_one_removes_exactly_that_command_and_the_rest_keep_their_order() -> None:
    clock = _FakeClock()
    server = _offline_server(clock, status=lambda: vfa_pb2.Status())
    for at_s in (5, 3, 4, 2, 6):
        assert server.handle_command_payload(_payload("az", 0.1 * at_s, apply_at_sim_time_us=at_s * 1_000_000)).accepted
    reply = _cancel(server, command_id=2)   # the one due at 3 s, inside the heap
    assert reply.accepted and reply.reason == "" and reply.pending_commands == 4
    assert [(c.command_id, c.effective_sim_time_us, c.command.value) for c in reply.cancelled] == [
        (2, 3_000_000, pytest.approx(0.3))]
    assert reply.request.command_id == 2 and reply.request.origin == "test" and reply.sim_time_us == 1_000_000
    assert [c.command_id for c in server.take_due(10_000_000)] == [4, 3, 1, 5]   # 2 s, 4 s, 5 s, 6 s
    assert server.cancelled_count == 1 and server.counters()["cancelled"] == 1
    assert server.status_snapshot().commands_cancelled == 1


def test_cancel_all_empties_a_full_queue_and_commanding_works_again() -> None:
    server = _offline_server()
    _fill(server, DEFAULT_MAX_PENDING)
    assert not server.handle_command_payload(_payload("az", -1.0)).accepted   # full: the 22 hours
    reply = _cancel(server, all=True)
    assert reply.accepted and reply.pending_commands == 0 and len(reply.cancelled) == DEFAULT_MAX_PENDING
    assert [c.command_id for c in reply.cancelled] == list(range(1, DEFAULT_MAX_PENDING + 1))   # application order
    assert server.pending_count == 0 and server.take_due(FAR_US + 10**9) == []   # none of them is ever applied
    step = server.handle_command_payload(_payload("az", -1.0))
    assert step.accepted and step.command_id == DEFAULT_MAX_PENDING + 1
    assert [c.command_id for c in server.take_due(step.effective_sim_time_us)] == [step.command_id]
    empty = _cancel(server, all=True)   # nothing pending: accepted, removes nothing
    assert empty.accepted and list(empty.cancelled) == [] and empty.pending_commands == 0
    assert server.cancelled_count == DEFAULT_MAX_PENDING


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (vfa_pb2.CancelRequest(command_id=99), "command_id: no command 99 was accepted (the last accepted is 3); "
                                               "`vfa-ground pending` lists the pending ones"),
        (vfa_pb2.CancelRequest(command_id=1), "command_id: command 1 is not pending (already applied or "
                                              "cancelled); `vfa-ground pending` lists the pending ones"),
        (vfa_pb2.CancelRequest(command_id=2, all=True), "command_id: give a command id or all, not both "
                                                        "(got command id 2 and all)"),
        (vfa_pb2.CancelRequest(origin="nobody"), "command_id: expected a command id (1 or more) or all, got neither"),
        (b"", "payload: empty, expected a serialized vfa.CancelRequest"),
        (vfa_pb2.Command(channel="az", value=1.0), "payload: not a vfa.CancelRequest"),   # a command sent here
    ],
)
def test_a_cancel_of_a_command_not_pending_or_a_bad_request_is_refused_and_removes_nothing(
        payload: object, reason: str) -> None:
    server = _offline_server()
    _fill(server, 3, at_us=1_000_000)       # all due at the next step (1 s) ...
    [applied] = server.take_due(1_000_000)  # ... one taken by the loop: id 1 is applied, not pending
    assert applied.command_id == 1
    data = payload if isinstance(payload, bytes) else payload.SerializeToString()  # type: ignore[attr-defined]
    reply = server.handle_cancel_payload(data)
    assert not reply.accepted and reply.reason.startswith(reason), reply.reason
    assert list(reply.cancelled) == [] and reply.pending_commands == 2
    assert [c.command_id for c in server.pending_commands()] == [2, 3] and server.cancelled_count == 0
    assert server.counters()["cancel_refused"] == 1
    assert "no command 1 was accepted (none accepted yet)" in _cancel(_offline_server(), command_id=1).reason


def _race_cancels_against_the_loop(count: int) -> tuple[list[int], list[int], list[int]]:
    """``count`` commands, one per 10 ms step from 1 s; the control loop takes every step on one thread
    while this one asks to cancel each id, the last first. (applied, cancelled, refused) ids."""
    server = _offline_server(max_pending=count)
    for i in range(count):
        assert server.handle_command_payload(_payload("az", 0.5, apply_at_sim_time_us=1_000_000 + 10_000 * i)).accepted
    applied: list[int] = []
    start = threading.Event()

    def control_loop() -> None:
        start.wait()
        for step in range(count):
            applied.extend(c.command_id for c in server.take_due(1_000_000 + 10_000 * step))

    loop = threading.Thread(target=control_loop)
    loop.start()
    cancelled: list[int] = []
    refused: list[int] = []
    start.set()
    for command_id in range(count, 0, -1):   # from the far end: the hole is refilled while the loop pops the head
        reply = _cancel(server, command_id=command_id)
        if reply.accepted:
            assert [c.command_id for c in reply.cancelled] == [command_id]
            cancelled.append(command_id)
        else:
            assert reply.reason.startswith(f"command_id: command {command_id} is not pending (already applied")
            refused.append(command_id)
    loop.join(5)
    assert not loop.is_alive()
    assert server.pending_count == 0 and server.cancelled_count == len(cancelled)
    return applied, cancelled, refused


def test_cancelling_while_the_loop_takes_commands_hands_each_out_exactly_once() -> None:
    """Every command is either applied or cancelled, never both, never lost; cancelling one the loop
    took is refused; the loop still applies in order. Thread switches are forced often so that the
    cancels and ``take_due`` interleave (without it the cancels all finish in one time slice)."""
    import sys

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        races = 0
        for _ in range(8):   # several runs: a lost or doubled command shows in a narrow window only
            applied, cancelled, refused = _race_cancels_against_the_loop(200)
            assert sorted(applied + cancelled) == list(range(1, 201))   # each exactly once
            assert sorted(refused) == sorted(applied)                   # refused exactly because applied
            assert applied == sorted(applied)
            races += bool(applied and cancelled)
    finally:
        sys.setswitchinterval(interval)
    assert races, "the cancels and the loop never interleaved"


def test_pending_and_cancel_queries_over_zenoh_and_every_cancel_is_published_for_the_log(server_and_client) -> None:
    server, client, _clock = server_and_client   # max_pending 3
    published: list[vfa_pb2.CancelReply] = []
    two = threading.Event()

    def on_cancel(sample: object) -> None:
        published.append(vfa_pb2.CancelReply.FromString(sample.payload.to_bytes()))  # type: ignore[attr-defined]
        if len(published) == 2:
            two.set()

    subscriber = client.declare_subscriber(COMMAND_CANCEL_KEY, on_cancel)
    time.sleep(0.2)  # let the subscription reach the server's publisher
    for i in range(3):
        send_command(client, _command("az", 0.5, apply_at_sim_time_us=FAR_US + i, origin="flood"), timeout_s=5)
    full = send_command(client, _command("az", -1.0), timeout_s=5)
    assert not full.accepted and "`vfa-ground cancel --all` removes them" in full.reason
    pending = query_pending(client, timeout_s=5)
    assert [c.command_id for c in pending.commands] == [1, 2, 3] and pending.max_pending == 3
    assert pending.commands[0].command.origin == "flood" and pending.commands[0].effective_sim_time_us == FAR_US
    refused = cancel_pending(client, vfa_pb2.CancelRequest(command_id=7, origin="test"), timeout_s=5)
    assert not refused.accepted and refused.reason.startswith("command_id: no command 7 was accepted")
    reply = cancel_pending(client, vfa_pb2.CancelRequest(all=True, origin="test"), timeout_s=5)
    assert reply.accepted and [c.command_id for c in reply.cancelled] == [1, 2, 3] and server.pending_count == 0
    assert two.wait(5)
    subscriber.undeclare()
    assert [(r.accepted, len(r.cancelled)) for r in published] == [(False, 0), (True, 3)]
    assert [r.seq for r in published] == [0, 1] and published[1].request.all
    assert send_command(client, _command("az", -1.0), timeout_s=5).accepted   # commanding works again
    assert query_status(client, timeout_s=5).commands_cancelled == 3
