"""Issue 25: the interactive session's lifecycle. Every death is noticed (the router's included),
every failure says so on one stderr line, a busy port says what to pass, the hints printed work,
progress shows on a terminal (nothing extra with ``--json``), a refused run leaves nothing, a finished
one leaves no secret, ``run.mcap`` is the latest log, and ``vfa-sitl up`` is documented."""

from __future__ import annotations

import json
import os
import pty
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_sitl_security import REPO, SHORT, _pids_of, _run_and_kill


def _sitl_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl.cli", *args]


def _wait_for(path: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} did not appear within {timeout_s} s"
        time.sleep(0.1)


# --- item 2: the router's death ------------------------------------------------------------------

@pytest.mark.sitl
def test_a_killed_router_fails_the_run_naming_the_router(tmp_path: Path, small_gain_table_path: Path):
    code, err, out = _run_and_kill(tmp_path, small_gain_table_path, "sitl.run.router {out}/session/router.json5",
                                   signal.SIGKILL)
    assert code == 1, err
    assert "the session's Zenoh router" in err and "died: killed by SIGKILL" in err, err
    assert "incomplete" not in err, "the router is to blame, not the log it starved"
    assert not (out / "summary.json").exists()


@pytest.mark.sitl
def test_a_killed_router_ends_up_with_one_error_line_and_no_success(tmp_path: Path, small_gain_table_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT.replace("duration_s = 20.0", "duration_s = 120.0"))
    out = tmp_path / "up"
    up = subprocess.Popen(_sitl_argv("up", str(scenario), "--gains", str(small_gain_table_path), "--duration", "60",
                                     "--out", str(out), "--live-port", "0", "--no-gcs"),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        _wait_for(out / "processes" / "sim.stderr", 90)
        time.sleep(3.0)
        routers = _pids_of(f"sitl.run.router {out}/session/router.json5")
        assert routers, "no router"
        for pid in routers:
            os.kill(pid, signal.SIGKILL)
        stdout, stderr = up.communicate(timeout=60)
    finally:
        if up.poll() is None:
            up.kill()
    assert up.returncode == 1, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("vfa-sitl up: error: ")]
    assert len(errors) == 1 and "Zenoh router" in errors[0] and "killed by SIGKILL" in errors[0], stderr
    assert "FAILED" in stdout and not stdout.lstrip().startswith("{"), "a human summary without --json"
    assert not (out / "ground.env").exists() and not any((out / "session").glob("*password*"))


# --- items 9 and 10: a busy port, the --insecure hint --------------------------------------------

@pytest.mark.sitl
def test_a_busy_live_port_says_what_to_pass_or_falls_back_on_the_default(tmp_path: Path,
                                                                         small_gain_table_path: Path):
    from sitl.run.launcher import LaunchError, LiveProcess, start_live_view
    from sitl.run.session import SitlSession

    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        refused = subprocess.run(_sitl_argv("up", "--gains", str(small_gain_table_path), "--duration", "5", "--out",
                                            str(tmp_path / "up"), "--live-port", str(port), "--no-gcs"),
                                 capture_output=True, text=True, timeout=120, cwd=REPO)
        assert refused.returncode == 1, refused.stderr
        assert f"--live-port {port}" in refused.stderr and "--live-port 0" in refused.stderr \
            and "--no-live" in refused.stderr, refused.stderr
        assert "Traceback" not in refused.stderr
        with SitlSession(tmp_path / "session") as session:
            with pytest.raises(LaunchError, match="--live-port 0"):
                start_live_view(LiveProcess(tmp_path, session, port), tmp_path, session, fallback=False)
            live = start_live_view(LiveProcess(tmp_path, session, port), tmp_path, session, fallback=True)
            try:
                assert live.port not in (None, 0, port)
            finally:
                live.stop()
    finally:
        busy.close()


@pytest.mark.sitl
def test_the_hint_of_an_insecure_up_works(tmp_path: Path, small_gain_table_path: Path):
    out = tmp_path / "up"
    stderr_path = tmp_path / "up.stderr"
    with stderr_path.open("w") as stderr_file:
        up = subprocess.Popen(_sitl_argv("up", "--gains", str(small_gain_table_path), "--duration", "40", "--out",
                                         str(out), "--live-port", "0", "--no-gcs", "--insecure", "--json"),
                              stdout=subprocess.PIPE, stderr=stderr_file, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 90
        hint = None
        while hint is None and time.monotonic() < deadline:
            found = re.search(r"try `(vfa-ground status [^`]+)`", stderr_path.read_text())
            hint = found.group(1) if found else None
            time.sleep(0.2)
        assert hint is not None, stderr_path.read_text()
        assert "--insecure" in hint
        argv = [sys.executable, "-m", "ground.cli", *shlex.split(hint)[1:]]
        status = subprocess.run(argv, capture_output=True, text=True, timeout=30, cwd=REPO)
        while status.returncode == 3 and time.monotonic() < deadline:   # no answer yet: the fsw is starting
            time.sleep(0.5)
            status = subprocess.run(argv, capture_output=True, text=True, timeout=30, cwd=REPO)
        assert status.returncode == 0, status.stderr
    finally:
        up.send_signal(signal.SIGINT)
        stdout, _ = up.communicate(timeout=60)
    assert up.returncode == 0, stderr_path.read_text()
    result = json.loads(stdout)
    assert result["ok"] is True and result["log_problems"] == [], result


# --- item 6: progress on a terminal, nothing extra with --json -----------------------------------

def _run_with_stderr_on_a_terminal(argv: list[str], timeout_s: float) -> tuple[int, str]:
    controller, terminal = pty.openpty()
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=terminal, stdin=subprocess.DEVNULL, cwd=REPO)
    os.close(terminal)
    chunks = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            chunk = os.read(controller, 65536)
        except OSError:   # EIO: the process closed the terminal
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(controller)
    return process.wait(timeout=30), b"".join(chunks).decode(errors="replace")


@pytest.mark.sitl
def test_run_shows_each_long_phase_on_a_terminal_and_nothing_extra_with_json(tmp_path: Path,
                                                                             small_gain_table_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT.replace("duration_s = 20.0", "duration_s = 120.0"))
    base = ["run", str(scenario), "--gains", str(small_gain_table_path)]
    code, shown = _run_with_stderr_on_a_terminal(_sitl_argv(*base, "--out", str(tmp_path / "tty")), 240)
    assert code == 0, shown
    assert "kernels" in shown and "kernels ready in" in shown, shown
    assert re.search(r"flight +[0-9.]+ of 120 s simulated", shown), shown
    code, shown = _run_with_stderr_on_a_terminal(_sitl_argv(*base, "--out", str(tmp_path / "json"), "--json"), 240)
    assert code == 0, shown
    assert "kernels" not in shown and "simulated" not in shown and "vfa-sitl:" not in shown, shown


# --- items 7, 14, 18, 19: messages, files, documentation (no process) ----------------------------

def test_a_failed_run_names_the_process_and_omits_empty_sections():
    from sitl.run.launcher import run_failure_message

    text = run_failure_message((4, -9), {"sim": "", "fsw": "  \n"})
    assert text == "the run failed: the flight software died: killed by SIGKILL; the simulator lost its peer (exit 4)"
    text = run_failure_message((1, 4), {"sim": "vfa-sim: error: boom\n", "fsw": ""})
    assert "the simulator:\n    vfa-sim: error: boom" in text and "flight software:" not in text


def test_a_run_refused_before_it_flies_leaves_no_out_directory(tmp_path: Path, capsys: pytest.CaptureFixture):
    from sitl.cli import main

    out = tmp_path / "never"
    code = main(["run", str(REPO / "scenarios" / "seed-fig1.toml"), "--gains", str(tmp_path / "missing.json"),
                 "--out", str(out)])
    assert code == 2
    assert "missing.json" in capsys.readouterr().err
    assert not out.exists()


def test_run_mcap_is_the_latest_log_and_older_logs_stay(tmp_path: Path):
    from sitl.run.launcher import LATEST_LOG_NAME, link_latest_log

    first, second = tmp_path / "vfa-1.mcap", tmp_path / "vfa-2.mcap"
    first.write_bytes(b"one")
    assert link_latest_log(first) == tmp_path / LATEST_LOG_NAME
    second.write_bytes(b"two")
    link_latest_log(second)
    assert (tmp_path / LATEST_LOG_NAME).read_bytes() == b"two" and first.read_bytes() == b"one"
    assert os.readlink(tmp_path / LATEST_LOG_NAME) == "vfa-2.mcap"   # relative: the directory can move
    (tmp_path / LATEST_LOG_NAME).unlink()
    (tmp_path / LATEST_LOG_NAME).write_bytes(b"a user's file")
    assert link_latest_log(second) is None and (tmp_path / LATEST_LOG_NAME).read_bytes() == b"a user's file"


def test_vfa_sitl_up_is_documented_flags_exit_codes_and_json():
    from sitl.cli import build_parser

    parser = build_parser()
    up = next(action for action in parser._subparsers._group_actions[0].choices.items() if action[0] == "up")[1]
    text = (REPO / "docs" / "sitl-processes.md").read_text()
    section = text[text.index("## `vfa-sitl up`"):]
    for action in up._actions:
        for option in action.option_strings:
            if option not in ("-h", "--help"):
                assert f"`{option}" in section, f"docs/sitl-processes.md does not document vfa-sitl up {option}"
    for key in ("ok", "error", "ended_by", "log_problems", "log_checked", "log_unchecked_reason", "exit_codes",
                "log_latest", "ground_env", "session"):
        assert f"`{key}`" in section, key
    assert "Exit codes" in section
    assert "mcap recover" not in (REPO / "docs" / "sitl-contracts.md").read_text()


def test_up_checks_its_log_and_says_when_it_cannot(tmp_path: Path):
    """Issue 25, item 2: ``up`` holds its log to ``log_completeness`` as ``run`` does; a session stopped
    while a process was still starting has no summary to check against: said, not a failure."""
    from proto.topics import CONTROL_KEY, TRUTH_KEY
    from sitl.run.launcher import LoggerProcess, up_log_check

    logger = LoggerProcess(tmp_path, None)
    assert up_log_check(logger, 0, {}, {}) == (["the logger never started writing"], None)
    logger.log_path = tmp_path / "vfa-1.mcap"
    problems, _ = up_log_check(logger, 0, {"x": 1}, {"x": 1})
    assert problems and "wrote no summary" in problems[0]
    assert up_log_check(logger, -9, {}, {})[0] == ["the logger exited with -9"]
    sim, fsw = {"control_period_us": 10_000, "sim_time_s": 1.0}, {"steps": 101}
    record = {"first_seq": 0, "messages": 101, "missing": 0}
    (tmp_path / "vfa-1.summary.json").write_text(json.dumps({"channels": {TRUTH_KEY: record, CONTROL_KEY: record}}))
    assert up_log_check(logger, 0, sim, fsw) == ([], None)
    cut = {"channels": {TRUTH_KEY: {**record, "messages": 60}, CONTROL_KEY: record}}
    (tmp_path / "vfa-1.summary.json").write_text(json.dumps(cut))
    assert up_log_check(logger, 0, sim, fsw)[0] == ["vfa/sim/truth: 60 messages logged, 101 published"]
    problems, unchecked = up_log_check(logger, 0, {}, fsw)
    assert problems == [] and unchecked.startswith("the simulator wrote no summary (stopped while starting)")


@pytest.mark.parametrize("mode", ["--realtime", "--campaign", "--processes"])
def test_bench_refuses_an_uncertainty_scale_it_would_ignore(mode: str, capsys: pytest.CaptureFixture):
    from sitl.cli import main

    assert main(["bench", mode, "--uncertainty-scale", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "--uncertainty-scale" in err and mode in err and "0.5" in err
