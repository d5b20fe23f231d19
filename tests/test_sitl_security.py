"""Issue 10: sessions are isolated and authenticated; a run never reports a wrong result silently.

Each test has its own session (router on a free port, namespace, per-role passwords, ACL) and real
processes, sockets, Zenoh sessions and MCAP files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from ground.command_client import NoAnswerError, query_status, send_command
from proto.generated import vfa_pb2
from proto.topics import CONTROL_KEY, TRUTH_KEY
from proto.zenoh_access import AccessRole
from proto.zenoh_session import ZenohSessionError, open_session
from sitl.bench.processes import ProcessPair
from sitl.run.launcher import LoggerProcess, log_completeness
from sitl.run.session import SitlSession

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
SHORT = """
[scenario]
name = "security-short"
duration_s = 20.0
evaluation_start_s = 5.0
[trim]
eta_deg = 10.0
[actuator]
time_constant_s = 1.5
[uncertainty]
preset = "seed"
scale = 0.15
[[commands]]
time_s = 0.0
eta_deg = 10.0
[[commands]]
time_s = 4.0
az = -1.5
[[commands]]
time_s = 12.0
az = -0.5
"""
FORGED_AZ_CMD = 12345.0


def _strict_json(text: str) -> dict:
    def refuse(constant: str) -> None:
        raise ValueError(f"not JSON: bare {constant}")

    return json.loads(text, parse_constant=refuse)


def _sitl(args: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl.cli", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, **kwargs)


def test_without_the_right_credentials_nobody_commands_or_reads(tmp_path: Path, small_gain_table_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", fsw_args=["--eta-cmd", "10"])
    session = pair.session
    with pair:
        pair.start_fsw()
        with pair.observer() as ground:
            status = query_status(ground, timeout_s=20.0)   # the right role is answered
            assert status.process == "vfa-fsw" and status.session == session.namespace
        # no credentials at all: the router refuses the connection
        anonymous = session.settings(AccessRole.GROUND)
        anonymous = type(anonymous)(mode="client", connect=anonymous.connect, namespace=session.namespace,
                                    connect_timeout_ms=1500)
        with pytest.raises(ZenohSessionError):
            open_session(anonymous)
        # a wrong password: refused, and the router counts it
        wrong = type(anonymous)(mode="client", connect=anonymous.connect, namespace=session.namespace,
                                connect_timeout_ms=1500, user="ground", password="not-the-password")
        with pytest.raises(ZenohSessionError):
            open_session(wrong)
        # the logger's credentials read but cannot command (nor ask the status)
        with open_session(session.settings(AccessRole.LOGGER)) as logger:
            with pytest.raises(NoAnswerError):
                send_command(logger, vfa_pb2.Command(channel="az", value=5.0, origin="logger"), timeout_s=1.5)
            with pytest.raises(NoAnswerError):
                query_status(logger, timeout_s=1.5)
        # the simulator's credentials cannot command either
        with open_session(session.settings(AccessRole.SIM)) as sim:
            with pytest.raises(NoAnswerError):
                send_command(sim, vfa_pb2.Command(channel="az", value=5.0, origin="sim"), timeout_s=1.5)
        with pair.observer() as ground:
            status = query_status(ground, timeout_s=10.0)
            assert status.commands_accepted == 0 and status.commands_rejected == 0
    assert session.describe()["auth_refused"] >= 1, session.router_log()[-2000:]


def test_forged_telemetry_from_the_ground_never_reaches_the_mcap(tmp_path: Path, small_gain_table_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT.replace("duration_s = 20.0", "duration_s = 8.0").replace("time_s = 12.0", "time_s = 6.0"))
    session = SitlSession(tmp_path)
    logger = LoggerProcess(tmp_path, session)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", session=session, speedup=4.0,
                       fsw_args=["--eta-cmd", "10"])
    with session:
        logger.start()
        with pair, pair.observer() as ground:
            pair.start()
            forged_control = vfa_pb2.ControlTelemetry(sim_time_us=1_000_000, seq=5, az_cmd=FORGED_AZ_CMD)
            forged_truth = vfa_pb2.Truth(sim_time_us=1_000_000, seq=5, az=FORGED_AZ_CMD)
            for _ in range(200):
                ground.put(CONTROL_KEY, forged_control.SerializeToString())
                ground.put(TRUTH_KEY, forged_truth.SerializeToString())
                time.sleep(0.005)
            codes = pair.wait(120.0)
        code = logger.stop()
        assert code in (0, -signal.SIGINT, 130), f"logger exit {code} at stop:\n{logger.stderr[-3000:]}"
    assert codes == (0, 0), pair.stderr("sim") + pair.stderr("fsw")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    forged = 0
    with logger.log_path.open("rb") as stream:
        for _, channel, _, message in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[CONTROL_KEY, TRUTH_KEY]):
            value = message.az_cmd if channel.topic == CONTROL_KEY else message.az
            forged += int(value == FORGED_AZ_CMD)
    assert forged == 0
    with logger.log_path.open("rb") as stream:   # the log names its session
        metadata = {record.name: record.metadata for record in make_reader(stream).iter_metadata()}
    assert metadata["vfa.log"]["namespace"] == session.namespace == f"sitl/{session.session_id}"
    sim_summary, fsw_summary = pair.summaries()
    log_summary = json.loads(logger.log_path.with_suffix(".summary.json").read_text())
    assert log_completeness(log_summary, sim_summary, fsw_summary) == []


def test_up_and_run_at_once_each_get_only_their_own_commands_and_telemetry(tmp_path: Path,
                                                                           small_gain_table_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    gains = str(small_gain_table_path)
    solo = _sitl(["run", str(scenario), "--gains", gains, "--out", str(tmp_path / "solo"), "--json"], 240)
    assert solo.returncode == 0, solo.stderr
    up = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", str(scenario), "--gains", gains, "--duration", "60",
                           "--out", str(tmp_path / "up"), "--live-port", "0", "--no-gcs",  # its own ports only
                           "--json"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        ground_env = tmp_path / "up" / "ground.env"
        deadline = time.monotonic() + 90
        while not ground_env.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        concurrent = _sitl(["run", str(scenario), "--gains", gains, "--out", str(tmp_path / "concurrent"), "--json"],
                           240)
        status = subprocess.run([sys.executable, "-m", "ground.cli", "status", "--json", "--env", str(ground_env)],
                                capture_output=True, text=True, timeout=30)
    finally:
        up.send_signal(signal.SIGINT)
        out, err = up.communicate(timeout=90)
    assert concurrent.returncode == 0, concurrent.stderr
    a = _strict_json((tmp_path / "solo" / "summary.json").read_text())
    b = _strict_json((tmp_path / "concurrent" / "summary.json").read_text())
    for key in ("az_rms_error", "eta_max_error_deg", "az_peak_error", "eta_peak_error_deg", "diverged"):
        assert a[key] == b[key], key
    assert b["log_sequence_gaps"] == 0
    assert a["session"]["session_id"] != b["session"]["session_id"]
    assert a["session"]["zenoh_authentication"] and a["signing"] is True
    # the up session's flight software saw none of the run's scenario commands
    assert status.returncode == 0, status.stderr
    assert json.loads(status.stdout)["commands_accepted"] == 0
    result = json.loads(out.strip().splitlines()[-1])
    assert result["ended_by"].startswith("signal"), err
    assert result["session"]["session_id"] not in (a["session"]["session_id"], b["session"]["session_id"])


def _pids_of(fragment: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if fragment in command:
                pids.append(int(entry.name))
    return pids


def _run_and_kill(tmp_path: Path, gains: Path, process_fragment: str, signal_number: int) -> tuple[int, str, Path]:
    """``vfa-sitl run`` of a 120 s scenario; 2 s into the flight, ``signal_number`` to the run's own
    process whose command line holds ``process_fragment`` (``{out}`` is the run directory). Returns
    the launcher's exit code, its stderr and the run directory."""
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT.replace("duration_s = 20.0", "duration_s = 120.0"))
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", str(scenario), "--gains", str(gains), "--out",
                            str(out), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (out / "processes" / "sim.stderr").exists():
            time.sleep(0.1)
        time.sleep(2.0)
        victims = _pids_of(process_fragment.format(out=out))
        assert victims, f"no process matching {process_fragment!r}"
        for pid in victims:
            os.kill(pid, signal_number)
        _, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
    return run.returncode, err, out


def test_a_logger_stopped_mid_run_fails_the_run(tmp_path: Path, small_gain_table_path: Path):
    code, err, out = _run_and_kill(tmp_path, small_gain_table_path, "ground.cli log --out {out}", signal.SIGTERM)
    assert code == 1, err
    assert "logger" in err and ("incomplete" in err or "stopped during the run" in err), err
    assert not (out / "summary.json").exists()


def test_a_killed_flight_software_fails_the_run_naming_it(tmp_path: Path, small_gain_table_path: Path):
    code, err, out = _run_and_kill(tmp_path, small_gain_table_path, "--summary-json {out}/processes/fsw-summary.json",
                                   signal.SIGKILL)
    assert code == 1, err
    assert "the flight software died: killed by SIGKILL" in err, err
    assert not (out / "summary.json").exists()


def test_run_failures_and_log_gaps_are_named() -> None:
    from sitl.run.launcher import describe_exit, process_failure

    assert process_failure((4, -9)) == ("the flight software died: killed by SIGKILL; "
                                        "the simulator lost its peer (exit 4)")
    assert describe_exit("sim", None).startswith("the simulator was still running")
    sim = {"control_period_us": 10_000, "sim_time_s": 1.0}
    fsw = {"steps": 101}
    whole = {"channels": {TRUTH_KEY: {"first_seq": 0, "messages": 101, "missing": 0},
                          CONTROL_KEY: {"first_seq": 0, "messages": 101, "missing": 0}}}
    assert log_completeness(whole, sim, fsw) == []
    cut = {"channels": {TRUTH_KEY: {"first_seq": 0, "messages": 25, "missing": 0},
                        CONTROL_KEY: {"first_seq": 0, "messages": 90, "missing": 11, "gaps": [{}]}}}
    problems = log_completeness(cut, sim, fsw)
    assert any("vfa/sim/truth: 25 messages logged, 101 published" in p for p in problems)
    assert any("vfa/fsw/control: 11 messages missing in 1 gaps" in p for p in problems)
    assert log_completeness({"channels": {}}, sim, fsw) == ["vfa/sim/truth: no message in the log",
                                                            "vfa/fsw/control: no message in the log"]
    # a flight software stopped before its first step (an up session stopped at once) published no control
    # message: none is missing; the simulator's truth still is
    assert log_completeness({"channels": {}}, sim, {"steps": 0}) == ["vfa/sim/truth: no message in the log"]
    assert log_completeness({"channels": {}}, {"control_period_us": 10_000, "sim_time_s": 0.0, "samples_sent": 0},
                            {"steps": 0}) == []   # both stopped before their first period


@pytest.mark.parametrize("argv, path", [
    (["sitl.cli", "run", "scenarios", "--inprocess"], "scenarios"),
    (["sitl.cli", "run", "scenarios/seed-fig1.toml", "--inprocess", "--out", "README.md/out"], "README.md/out"),
    (["fsw.cli", "run", "--gains", "scenarios", "--link", "udp:127.0.0.1:9", "--insecure"], "scenarios"),
    (["simulator.cli", "serve", "--scenario", "scenarios", "--insecure"], "scenarios"),
    (["ground.cli", "log", "--out", "README.md/logs", "--insecure"], "README.md/logs"),
    (["ground.cli", "plot", "scenarios", "-o", "x.png"], "scenarios"),
])
def test_every_cli_path_error_names_the_path_and_exits_2(argv: list[str], path: str):
    result = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert result.returncode == 2, result.stderr
    assert path in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_session_files_are_private_and_namespaced(tmp_path: Path):
    with SitlSession(tmp_path) as session:
        env_file = session.write_ground_env(tmp_path / "ground.env")
        assert env_file.stat().st_mode & 0o777 == 0o600
        assert session.secrets_dir.stat().st_mode & 0o777 == 0o700
        for role in AccessRole:
            assert session.password_file(role).stat().st_mode & 0o777 == 0o600
        text = env_file.read_text()
        assert f"VFA_ZENOH_NAMESPACE=sitl/{session.session_id}" in text and "VFA_ZENOH_USER=ground" in text
        # two sessions never share a port, a namespace or a password
        with SitlSession(tmp_path / "other") as other:
            assert other.router_port != session.router_port and other.namespace != session.namespace
            assert set(other.passwords.values()).isdisjoint(session.passwords.values())
            # a client of one router with the other's password is refused
            settings = session.settings(AccessRole.GROUND, password=other.passwords[AccessRole.GROUND])
            with pytest.raises((ZenohSessionError, zenoh.ZError)):
                open_session(type(settings)(mode="client", connect=settings.connect, user="ground",
                                            password=settings.password, connect_timeout_ms=1500))
