"""`vfa-ground` step/mode/adaptation/status as subprocesses against a real command server on Zenoh."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fsw.command_server import CommandServer
from proto.generated import vfa_pb2
from proto.zenoh_session import free_loopback_port, loopback_endpoint, open_session, peer_settings

# Every test here starts a process (issue 24: crossing a process boundary makes a test sitl).
pytestmark = pytest.mark.sitl


REPO = Path(__file__).resolve().parents[1]
EFFECTIVE_SIM_TIME_US = 4_560_000


def _environment() -> dict[str, str]:
    return {name: value for name, value in os.environ.items() if not name.startswith("VFA_ZENOH_")}


def run_ground(*arguments: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess[str]:
    """Run ``python -m ground.cli ARGUMENTS`` (the ``vfa-ground`` console script's code)."""
    return subprocess.run([sys.executable, "-m", "ground.cli", *arguments], cwd=REPO, env=_environment(),
                          capture_output=True, text=True, timeout=timeout_s)


@pytest.fixture(scope="module")
def command_server() -> Iterator[tuple[CommandServer, list[str]]]:
    """A flight-software-side command server on a loopback peer; yields it and the CLI's Zenoh flags."""
    port = free_loopback_port()
    session = open_session(peer_settings(listen_ports=[port]))
    status = vfa_pb2.Status(sim_time_us=4_550_000, mode=vfa_pb2.CONTROLLER_MODE_BASELINE, rate_hz=100.0,
                            link_up=True)
    server = CommandServer(session, next_step_sim_time_us=lambda: EFFECTIVE_SIM_TIME_US, status=lambda: status)
    # unit test of the CLI against a bare peer: no router, so no credentials (--insecure)
    yield server, ["--zenoh-connect", loopback_endpoint(port), "--zenoh-listen=", "--insecure"]
    server.close()
    session.close()


def test_step_az_is_accepted_with_the_effective_simulation_time(command_server) -> None:
    server, zenoh_flags = command_server
    server.drain()
    result = run_ground("step", "az", "-1", "--json", *zenoh_flags)
    assert result.returncode == 0, result.stderr
    answer = json.loads(result.stdout)
    assert answer["accepted"] is True and answer["channel"] == "az" and answer["value_ft_s2"] == -1.0
    assert answer["effective_sim_time_us"] == EFFECTIVE_SIM_TIME_US
    assert answer["effective_sim_time_s"] == pytest.approx(4.56)
    applied = server.take_due(EFFECTIVE_SIM_TIME_US)
    assert [(command.channel, command.value) for command in applied] == [("az", -1.0)]


def test_step_eta_is_given_in_degrees_and_sent_in_radians(command_server) -> None:
    server, zenoh_flags = command_server
    server.drain()
    result = run_ground("step", "eta", "10.5", "--json", *zenoh_flags)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["value_deg"] == pytest.approx(10.5)
    [applied] = server.drain()
    assert applied.value == pytest.approx(math.radians(10.5))


@pytest.mark.parametrize(
    ("arguments", "reason_start"),
    [
        (["step", "az", "nan"], "value: A_z command nan"),
        (["step", "az", "7"], "value: A_z command 7 ft/s^2 outside [-2.5, 2.5] ft/s^2"),
        (["step", "eta", "20"], "value: eta command 0.349066 rad (20 deg) outside [8, 14] deg"),
        (["step", "pitch", "1"], "channel: unknown channel 'pitch'"),
        (["mode", "rd9"], "mode: unknown controller mode 'rd9'"),
        (["adaptation", "pause"], "adaptation: unknown action 'pause'"),
    ],
)
def test_bad_commands_print_accepted_false_and_exit_non_zero(command_server, arguments: list[str],
                                                             reason_start: str) -> None:
    server, zenoh_flags = command_server
    server.drain()
    result = run_ground(*arguments, "--json", *zenoh_flags)
    assert result.returncode == 1, result.stderr
    answer = json.loads(result.stdout)
    assert answer["accepted"] is False and answer["rejected_by"] == "vfa-fsw"
    assert answer["reason"].startswith(reason_start)
    assert server.drain() == []  # never applied


def test_a_value_that_is_not_a_number_is_refused_before_sending(command_server) -> None:
    _server, zenoh_flags = command_server
    result = run_ground("step", "az", "one", "--json", *zenoh_flags)
    assert result.returncode == 1
    answer = json.loads(result.stdout)
    assert answer == {"accepted": False, "answered": False, "channel": "az", "rejected_by": "vfa-ground",
                      "reason": "value: 'one' is not a number"}


def test_mode_and_adaptation_commands_are_accepted(command_server) -> None:
    server, zenoh_flags = command_server
    server.drain()
    assert run_ground("mode", "rd2", *zenoh_flags).returncode == 0
    result = run_ground("adaptation", "freeze", *zenoh_flags)
    assert result.returncode == 0 and result.stdout.startswith("accepted: adaptation freeze")
    assert [(c.channel, c.value) for c in server.drain()] == [("mode", "rd2"), ("adaptation", "freeze")]


def test_status_exits_zero_when_the_flight_software_answers(command_server) -> None:
    _server, zenoh_flags = command_server
    result = run_ground("status", "--json", *zenoh_flags)
    assert result.returncode == 0, result.stderr
    status = json.loads(result.stdout)
    assert status["answered"] is True and status["process"] == "vfa-fsw" and status["mode_name"] == "baseline"


def test_status_prints_every_field_also_an_unset_message_field(command_server) -> None:
    """The text form lists every Status field; ``realtime`` is unset in lockstep (it crashed on that)."""
    _, zenoh_flags = command_server
    result = run_ground("status", *zenoh_flags)
    assert result.returncode == 0, result.stderr
    assert "vfa-fsw answered: mode baseline" in result.stdout and "  realtime: (unset)" in result.stdout


def test_status_fails_clearly_and_quickly_when_nothing_answers() -> None:
    silent_endpoint = loopback_endpoint(free_loopback_port())
    started = time.monotonic()
    result = run_ground("status", "--timeout", "1", "--zenoh-connect", silent_endpoint, "--zenoh-listen=", "--insecure")
    elapsed = time.monotonic() - started
    assert result.returncode == 3
    assert "no answer on vfa/fsw/status within 1 s" in result.stderr
    assert elapsed < 8.0


def test_command_without_flight_software_reports_no_answer_in_json() -> None:
    silent_endpoint = loopback_endpoint(free_loopback_port())
    result = run_ground("step", "az", "1", "--json", "--timeout", "0.5", "--zenoh-connect", silent_endpoint,
                        "--zenoh-listen=", "--insecure")
    assert result.returncode == 3
    answer = json.loads(result.stdout)
    assert answer["accepted"] is False and answer["answered"] is False and "no answer" in answer["reason"]


# --- pending commands and cancelling (issue 25, item 4) -------------------------------------------------

FAR_AT_S = 80_000.0   # the flood: commands 80,000 s ahead held the queue for 22 hours


def test_pending_lists_commands_with_units_and_cancel_removes_one_or_refuses_clearly(command_server) -> None:
    server, zenoh_flags = command_server
    server.drain()
    assert run_ground("step", "az", "-1", "--at", "100", *zenoh_flags).returncode == 0
    assert run_ground("step", "eta", "10.5", "--at", "50", *zenoh_flags).returncode == 0
    first, second = (c.command_id for c in sorted(server.pending_commands(), key=lambda c: -c.effective_sim_time_us))
    result = run_ground("pending", *zenoh_flags)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    # the next step: 4.56 s, or 1 us later once an earlier test's take_due ran that step
    assert re.fullmatch(r"vfa-fsw answered: 2 commands pending \(the limit is 256\), next control step at sim "
                        r"t=4\.56000[01] s", lines[0]), lines[0]
    assert lines[1].startswith(f"  command {second}: eta command 10.5 deg, takes effect at sim t=50.000000 s, "
                               "from vfa-ground@")
    assert lines[2].startswith(f"  command {first}: A_z command -1.0 ft/s^2, takes effect at sim t=100.000000 s, ")
    listed = json.loads(run_ground("pending", "--json", *zenoh_flags).stdout)
    assert listed["pending_commands"] == 2 and listed["max_pending"] == 256
    assert [(c["command_id"], c["channel"], c["effective_sim_time_s"]) for c in listed["commands"]] == [
        (second, "eta", 50.0), (first, "az", 100.0)]
    assert listed["commands"][0]["value_deg"] == pytest.approx(10.5) and listed["commands"][1]["value_ft_s2"] == -1.0

    result = run_ground("cancel", str(first), *zenoh_flags)
    assert result.returncode == 0, result.stderr
    header, cancelled = result.stdout.splitlines()
    assert header == "cancelled 1 command, 1 still pending"
    assert cancelled.startswith(
        f"  command {first}: A_z command -1.0 ft/s^2, was to take effect at sim t=100.000000 s, from vfa-ground@")
    assert [c.command_id for c in server.pending_commands()] == [second]

    again = run_ground("cancel", str(first), "--json", *zenoh_flags)   # not pending any more: refused, exit 1
    assert again.returncode == 1, again.stderr
    answer = json.loads(again.stdout)
    assert answer["accepted"] is False and answer["rejected_by"] == "vfa-fsw" and answer["cancelled_ids"] == []
    assert answer["reason"].startswith(f"command_id: command {first} is not pending (already applied or cancelled)")
    for arguments, message in (
            (["abc"], "vfa-ground cancel: ID: expected a command id, an integer from 1 to 4294967295 "
                      "(`vfa-ground pending` lists them), got 'abc'"),
            (["0"], "got '0'"),
            ([], "vfa-ground cancel: give exactly one of a command ID (`vfa-ground pending` lists them) and --all, "
                 "got neither"),
            (["3", "--all"], "got ID 3 and --all")):
        bad = run_ground("cancel", *arguments, *zenoh_flags)
        assert bad.returncode == 2 and bad.stdout == "", (arguments, bad.stdout, bad.stderr)
        assert len(bad.stderr.splitlines()) == 1 and message in bad.stderr, bad.stderr   # one line, no traceback
    assert [c.command_id for c in server.pending_commands()] == [second]   # nothing half-applied
    server.drain()


def test_a_flooded_queue_of_the_real_flight_software_is_listed_and_cleared_and_the_log_has_it(
        tmp_path: Path, small_gain_table_path: Path) -> None:
    """The issue's case on the real path: ``vfa-fsw run`` behind the session's router (auth, ACL), 260
    ground commands 80,000 s ahead, the CLI's refusal, ``pending``, ``cancel --all``, a step accepted
    again; the logger role can neither list nor cancel; the cancel is in the logger's MCAP."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from ground.command_client import NoAnswerError, cancel_pending, query_pending, query_status, send_command
    from proto.topics import COMMAND_CANCEL_KEY
    from proto.zenoh_access import AccessRole
    from sitl.bench.processes import ProcessPair
    from sitl.run.launcher import LoggerProcess
    from sitl.run.session import SitlSession

    scenario = tmp_path / "short.toml"
    scenario.write_text("[scenario]\nname = \"queue-flood\"\nduration_s = 5.0\n[trim]\neta_deg = 10.0\n")
    session = SitlSession(tmp_path)
    logger = LoggerProcess(tmp_path, session)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", session=session, fsw_args=["--eta-cmd", "10"])
    with session:
        logger.start()
        with pair:
            pair.start_fsw()   # it waits for the simulator; its command server answers meanwhile
            env = ["--env", str(session.write_ground_env(tmp_path / "ground.env"))]
            with open_session(session.settings(AccessRole.GROUND)) as ground:
                query_status(ground, timeout_s=30.0)
                acks = [send_command(ground, vfa_pb2.Command(channel="az", value=0.5, origin="flood",
                                                             apply_at_sim_time_us=round(FAR_AT_S * 1e6) + i),
                                     timeout_s=5.0) for i in range(260)]
            assert [ack.accepted for ack in acks] == [True] * 256 + [False] * 4
            refused = run_ground("step", "az", "-1", "--json", *env)
            assert refused.returncode == 1, refused.stderr
            assert json.loads(refused.stdout)["reason"] == (
                "queue: 256 commands already pending (the limit, future ones included; the next is due at sim "
                "t=80000 s): `vfa-ground pending` lists them, `vfa-ground cancel ID` or `vfa-ground cancel --all` "
                "removes them")
            with open_session(session.settings(AccessRole.LOGGER)) as logger_role:   # the ACL: ground only
                with pytest.raises(NoAnswerError):
                    query_pending(logger_role, timeout_s=1.5)
                with pytest.raises(NoAnswerError):
                    cancel_pending(logger_role, vfa_pb2.CancelRequest(all=True, origin="logger"), timeout_s=1.5)
            listed = run_ground("pending", *env)
            assert listed.returncode == 0, listed.stderr
            lines = listed.stdout.splitlines()
            assert len(lines) == 257
            assert lines[0].startswith("vfa-fsw answered: 256 commands pending (the limit is 256)")
            assert lines[1] == "  command 1: A_z command 0.5 ft/s^2, takes effect at sim t=80000.000000 s, from flood"
            cleared = run_ground("cancel", "--all", "--json", *env)
            assert cleared.returncode == 0, cleared.stderr
            answer = json.loads(cleared.stdout)
            assert answer["accepted"] is True and answer["cancelled_count"] == 256 and answer["pending_commands"] == 0
            assert answer["cancelled_ids"] == list(range(1, 257))
            step = run_ground("step", "az", "-1", "--json", *env)
            assert step.returncode == 0, step.stderr
            assert json.loads(step.stdout)["accepted"] is True and json.loads(step.stdout)["command_id"] == 257
            status = json.loads(run_ground("status", "--json", *env).stdout)
            assert status["commands_cancelled"] == 256 and status["pending_commands"] == 1
            time.sleep(0.5)   # let the logger receive the cancel publication before it stops
        code = logger.stop()
        assert code in (0, -2, 130), logger.stderr_path.read_text()
    with logger.log_path.open("rb") as stream:
        logged = [message for _, _, _, message in make_reader(stream, decoder_factories=[DecoderFactory()])
                  .iter_decoded_messages(topics=[COMMAND_CANCEL_KEY])]
    assert len(logged) == 1   # the logger role's attempts never reached the flight software
    assert logged[0].accepted and logged[0].request.all and logged[0].request.origin.startswith("vfa-ground@")
    assert [entry.command_id for entry in logged[0].cancelled] == list(range(1, 257))
    assert logged[0].cancelled[0].command.value == 0.5 and logged[0].cancelled[0].command.origin == "flood"
