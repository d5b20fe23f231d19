"""`vfa-ground` step/mode/adaptation/status as subprocesses against a real command server on Zenoh."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fsw.commands import CommandServer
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
