"""`vfa-ground` against a real authenticated session router (sitl.run.session): connection failures say
what is wrong (issue 25, item 8), ``--env`` works before and after the subcommand (item 5), negative
values reach the flight software (item 12) and ``status`` prints units (item 11)."""

from __future__ import annotations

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
from proto.zenoh_access import AccessRole
from proto.zenoh_session import (
    ENV_CONNECT,
    ENV_CONNECT_TIMEOUT_MS,
    ENV_NAMESPACE,
    ENV_PASSWORD,
    ENV_USER,
    free_loopback_port,
    loopback_endpoint,
    open_session,
)
from sitl.run.session import SitlSession

# Every test here starts a process (the session's router, the CLI): sitl (issue 24).
pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
NEXT_STEP_SIM_TIME_US = 2_000_000
SHORT_CONNECT_TIMEOUT_MS = "1500"   # the refusals wait this long (the router listens, Zenoh retries)


def run_ground(*arguments: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    """``python -m ground.cli ARGUMENTS`` (the console script's code), without the caller's Zenoh variables."""
    environment = {name: value for name, value in os.environ.items() if not name.startswith("VFA_ZENOH_")}
    return subprocess.run([sys.executable, "-m", "ground.cli", *arguments], cwd=REPO, env=environment,
                          capture_output=True, text=True, timeout=timeout_s)


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    """The single stderr line of a failed run (no traceback, no Rust source path of Zenoh's)."""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr and ".rs:" not in result.stderr, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SitlSession]:
    with SitlSession(tmp_path_factory.mktemp("ground-cli-errors")) as started:
        yield started


@pytest.fixture(scope="module")
def flight_software(session: SitlSession) -> Iterator[CommandServer]:
    """The flight software's command server, in this process, as the session's fsw user in its namespace."""
    zenoh_session = open_session(session.settings(AccessRole.FSW))
    status = vfa_pb2.Status(sim_time_us=1_990_000, process="vfa-fsw", mode=vfa_pb2.CONTROLLER_MODE_RD2,
                            eta_cmd=math.radians(10.0), az_cmd=-1.0, rate_hz=100.0, link_up=True,
                            clock=vfa_pb2.CLOCK_MODE_LOCKSTEP, session=session.namespace)
    server = CommandServer(zenoh_session, next_step_sim_time_us=lambda: NEXT_STEP_SIM_TIME_US, status=lambda: status)
    yield server
    server.close()
    zenoh_session.close()


def env_file(session: SitlSession, path: Path, **changes: str) -> Path:
    """The session's ground.env (``write_ground_env``), with ``changes`` (variable -> value) applied."""
    session.write_ground_env(path)
    lines = []
    for line in path.read_text().splitlines():
        name = line.partition("=")[0]
        lines.append(f"{name}={changes.pop(name)}" if name in changes else line)
    lines += [f"{name}={value}" for name, value in changes.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_env_works_before_and_after_the_subcommand_as_the_ground_env_header_says(
        session: SitlSession, flight_software: CommandServer, tmp_path: Path) -> None:
    path = session.write_ground_env(tmp_path / "ground.env")
    header = path.read_text().splitlines()[0]
    suggested = re.search(r"`vfa-ground ([^`]*)`", header)
    assert suggested is not None, header
    for arguments in (suggested.group(1).split(), ["--env", str(path), "status"], ["status", "--env", str(path)]):
        result = run_ground(*arguments)
        assert result.returncode == 0, (arguments, result.stderr)
        assert result.stdout.startswith("vfa-fsw answered: mode rd2"), result.stdout


def test_status_prints_every_value_with_its_unit(session: SitlSession, flight_software: CommandServer,
                                                 tmp_path: Path) -> None:
    result = run_ground("--env", str(session.write_ground_env(tmp_path / "ground.env")), "status")
    assert result.returncode == 0, result.stderr
    assert "  eta_cmd: 10 deg\n" in result.stdout and "  az_cmd: -1 ft/s^2\n" in result.stdout
    assert "  rate: 100 Hz\n" in result.stdout and "0.17453" not in result.stdout


def test_a_negative_infinite_value_reaches_the_flight_software_and_is_refused_naming_the_value(
        session: SitlSession, flight_software: CommandServer, tmp_path: Path) -> None:
    path = session.write_ground_env(tmp_path / "ground.env")
    flight_software.drain()
    refused = run_ground("step", "az", "-inf", "--env", str(path))
    assert refused.returncode == 1, refused.stderr
    assert refused.stdout.strip() == "rejected by vfa-fsw: value: A_z command -inf is not a finite number"
    accepted = run_ground("step", "az", "-1e0", "--env", str(path))
    assert accepted.returncode == 0, accepted.stderr
    assert [(command.channel, command.value) for command in flight_software.drain()] == [("az", -1.0)]


@pytest.mark.parametrize("user", ["ground", "mallory"], ids=["wrong-password", "unknown-user"])
def test_a_refused_login_says_authentication_refused_for_the_user(session: SitlSession, tmp_path: Path,
                                                                   user: str) -> None:
    path = env_file(session, tmp_path / "ground.env", **{ENV_USER: user, ENV_PASSWORD: "not-the-password",
                                                       ENV_CONNECT_TIMEOUT_MS: SHORT_CONNECT_TIMEOUT_MS})
    result = run_ground("status", "--env", str(path))
    assert result.returncode == 3
    line = one_error_line(result)
    assert f"authentication refused for user {user} at {session.endpoint} (wrong user or password?)" in line, line


def test_a_port_where_nothing_listens_says_no_router_at_once(session: SitlSession, tmp_path: Path) -> None:
    closed = loopback_endpoint(free_loopback_port())
    path = env_file(session, tmp_path / "ground.env", **{ENV_CONNECT: closed})   # connect timeout 10 s as written
    started = time.monotonic()
    result = run_ground("status", "--env", str(path))
    elapsed_s = time.monotonic() - started
    assert result.returncode == 3
    line = one_error_line(result)
    assert line.startswith("vfa-ground: cannot open zenoh client") and f"no router at {closed} (nothing listens" in line
    assert elapsed_s < 8.0   # the interpreter's start and a refused TCP connection, not the 10 s timeout


def test_a_wrong_namespace_says_which_namespace_was_tried(session: SitlSession, flight_software: CommandServer,
                                                         tmp_path: Path) -> None:
    path = env_file(session, tmp_path / "ground.env", **{ENV_NAMESPACE: "sitl/snotthisone"})
    result = run_ground("status", "--timeout", "1", "--env", str(path))
    assert result.returncode == 3
    line = one_error_line(result)
    assert line.startswith("vfa-ground: no answer on vfa/fsw/status within 1 s"), line
    assert "? Namespace tried: sitl/snotthisone (" in line, line
