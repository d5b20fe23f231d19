"""Issue 5, item 5: the launcher runs a scenario through the real processes (logger, flight
software, simulator), and its result equals the in-process run; the MCAP opens with the standard
reader and decodes with its embedded schemas; `vfa-sitl up` serves the ground CLI live."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ground.plot import read_log
from proto.topics import CONTROL_KEY

pytestmark = pytest.mark.sitl

LIVE_STEP_FT_S2 = -1.25   # no shipped scenario commands this value: its first sample is the live step's

SHORT = """
[scenario]
name = "launcher-short"
duration_s = 30.0
evaluation_start_s = 10.0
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
time_s = 5.0
az = -1.0
[[commands]]
time_s = 20.0
az = -2.0
"""


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_sitl_run_equals_inprocess_and_writes_a_standard_mcap(tmp_path: Path, small_gain_table_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    sitl = _run(["run", str(scenario), "--controller", "rd2", "--gains", str(small_gain_table_path), "--out",
                 str(tmp_path / "sitl"), "--json", "--plot"], timeout=240)
    assert sitl.returncode == 0, sitl.stderr
    inproc = _run(["run", str(scenario), "--controller", "rd2", "--gains", str(small_gain_table_path), "--inprocess",
                   "--json"], timeout=120)
    assert inproc.returncode == 0, inproc.stderr
    a, b = json.loads(sitl.stdout), json.loads(inproc.stdout)
    assert a["mode"] == "processes" and b["mode"] == "inprocess"
    assert a["diverged"] is False and b["diverged"] is False
    assert a["sim_time_s"] == b["sim_time_s"] == 30.0
    for key in ("az_rms_error", "eta_max_error_deg", "az_peak_error"):
        assert a[key] == pytest.approx(b[key], rel=0.05), key
    assert a["speed_factor_flight"] > a["speed_factor_including_setup"] > 0 and a["log_sequence_gaps"] == 0
    assert a["wall_time_s"] == pytest.approx(a["setup_wall_time_s"] + a["flight_wall_time_s"])
    assert "speed_factor" not in a["sim"] and a["sim"]["loop_speed_factor"] > 0   # issue 25, item 15: named
    assert Path(a["gain_table"]).is_absolute() and Path(a["log"]).is_absolute()
    assert Path(a["log_latest"]).resolve() == Path(a["log"]).resolve()          # issue 25, item 14
    assert not any((tmp_path / "sitl" / "session").glob("*password*")), "issue 25, item 18: no secret left"
    assert a["fsw"]["commands_applied"] == 3 and a["fsw"]["failsafe_entries"] == 0

    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    log = Path(a["log"])
    with log.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        assert {"vfa/sim/truth", "vfa/fsw/control", "vfa/fsw/adaptation", "vfa/fsw/timing"} <= topics
        assert all(summary.schemas[ch.schema_id].encoding == "protobuf" for ch in summary.channels.values())
        assert summary.chunk_indexes, "the log is chunked and indexed"
        truth = [m for _, ch, _, m in reader.iter_decoded_messages(topics=["vfa/sim/truth"])]
    assert len(truth) == 3001
    assert truth[-1].sim_time_us == 30_000_000
    assert (tmp_path / "sitl" / "tracking.png").stat().st_size > 1000


def test_a_scenario_adaptation_override_flies_the_same_through_the_processes(tmp_path: Path,
                                                                            small_gain_table_path: Path):
    """Issue 23: the [adaptation] table reaches the flight-software process (``--adaptation``) and the
    lockstep run equals the in-process run bit for bit with it; the override changes the flight."""
    scenario = tmp_path / "override.toml"
    scenario.write_text(SHORT.replace("scale = 0.15", "scale = 0.5")
                        + '\n[adaptation]\ngamma_scale = 0.25\nmodification = "dead-zone"\ndead_zone = 0.0005\n')
    plain = tmp_path / "plain.toml"
    plain.write_text(SHORT.replace("scale = 0.15", "scale = 0.5"))
    gains = ["--gains", str(small_gain_table_path), "--controller", "rd2", "--json"]
    sitl = _run(["run", str(scenario), *gains, "--out", str(tmp_path / "sitl")], timeout=240)
    assert sitl.returncode == 0, sitl.stderr
    inproc = _run(["run", str(scenario), *gains, "--inprocess"], timeout=120)
    base = _run(["run", str(plain), *gains, "--inprocess"], timeout=120)
    assert inproc.returncode == 0 and base.returncode == 0, inproc.stderr + base.stderr
    a, b, c = json.loads(sitl.stdout), json.loads(inproc.stdout), json.loads(base.stdout)
    assert a["adaptation"] == b["adaptation"] and a["adaptation"]["modification"] == "dead-zone"
    assert a["adaptation"]["gamma_m"] == pytest.approx(0.25 * c["adaptation"]["gamma_m"], rel=1e-15)
    for key in ("az_rms_error", "eta_max_error_deg", "az_peak_error"):
        assert a[key] == b[key], key        # bit for bit: the same numbers through the link
    assert b["az_rms_error"] != c["az_rms_error"]


def test_up_serves_the_ground_cli_live(tmp_path: Path, small_gain_table_path: Path):
    """`vfa-sitl up` with its ground tools on ports of this test's own: the Foxglove bridge on a free
    port, the MAVLink ground-station stream to a UDP socket the test listens on (issue 13)."""
    from pymavlink import mavutil

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.5)
    gcs_port = gcs.getsockname()[1]
    up = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--gains", str(small_gain_table_path),
                           "--duration", "20", "--out", str(tmp_path / "up"), "--live-port", "0", "--json",
                           "--gcs", f"udp:127.0.0.1:{gcs_port}"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    ground_env = tmp_path / "up" / "ground.env"
    heartbeats = []
    try:
        deadline = time.monotonic() + 90   # start-up of router, logger and both processes on a loaded 2-core VM
        status = None
        while time.monotonic() < deadline:
            if not ground_env.exists():
                time.sleep(0.2)
                continue
            status = subprocess.run([sys.executable, "-m", "ground.cli", "status", "--json", "--timeout", "2",
                                     "--env", str(ground_env)], capture_output=True, text=True, timeout=20)
            if status.returncode == 0 and json.loads(status.stdout).get("link_up"):
                break
            time.sleep(0.5)
        assert status is not None and status.returncode == 0, status.stderr if status else "no status"
        assert ground_env.stat().st_mode & 0o777 == 0o600
        step = subprocess.run([sys.executable, "-m", "ground.cli", "step", "az", str(LIVE_STEP_FT_S2), "--json",
                               "--env", str(ground_env)],
                              capture_output=True, text=True, timeout=20)
        assert step.returncode == 0, step.stdout + step.stderr
        ack = json.loads(step.stdout)
        assert ack["accepted"] is True and ack["effective_sim_time_us"] > 0
        bad = subprocess.run([sys.executable, "-m", "ground.cli", "step", "az", "nan", "--json", "--env",
                              str(ground_env)],
                             capture_output=True, text=True, timeout=20)
        assert bad.returncode != 0 and json.loads(bad.stdout)["accepted"] is False
        parser = mavutil.mavlink.MAVLink(None)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not heartbeats:
            try:
                datagram = gcs.recv(65535)
            except TimeoutError:
                continue
            for message in parser.parse_buffer(datagram) or ():
                if message.get_type() == "HEARTBEAT":
                    heartbeats.append(message)
    finally:
        gcs.close()
        out, err = up.communicate(timeout=60)
    assert up.returncode == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["ended_by"].startswith("duration") and result["exit_codes"] == [0, 0]
    assert result["ok"] and result["log_problems"] == [], result   # the log is checked as in run (issue 25, 2)
    assert not ground_env.exists() and not any((tmp_path / "up" / "session").glob("*password*"))
    assert "ground.env" in result["session"]["credentials_removed"]
    assert result["session"]["zenoh_authentication"] and result["session"]["signing"]
    assert Path(result["log"]).stat().st_size > 0
    assert result["live"].startswith("ws://127.0.0.1:") and not result["live"].endswith(":0")
    assert result["gcs"] == f"udp:127.0.0.1:{gcs_port}"
    assert heartbeats and heartbeats[0].type == mavutil.mavlink.MAV_TYPE_FIXED_WING, "no ground-station heartbeat"
    # the live step, sent while the loop runs: applied at the very step its acknowledgement names
    control = [message for _, message in read_log(Path(result["log"])).messages[CONTROL_KEY]]
    applied = [message.sim_time_us for message in control if message.az_cmd == LIVE_STEP_FT_S2]
    assert applied and applied[0] == ack["effective_sim_time_us"], (applied[:1], ack)


def test_a_200_hz_scenario_flies_through_the_processes_at_its_own_rate(tmp_path: Path, small_gain_table_path: Path):
    """Issue 26, item 1: the launcher never passed the scenario's rate, so a 200 Hz scenario failed
    ("--rate: the simulator samples every 5000 us (200 Hz), this flight software runs at 100 Hz")."""
    scenario = tmp_path / "fast.toml"
    scenario.write_text(SHORT.replace('duration_s = 30.0', 'duration_s = 8.0').replace('time_s = 20.0', 'time_s = 6.0')
                        .replace('evaluation_start_s = 10.0', 'evaluation_start_s = 2.0\n[simulation]\n'
                                 'control_rate_hz = 200.0\ninternal_step_s = 0.005'))
    sitl = _run(["run", str(scenario), "--gains", str(small_gain_table_path), "--out", str(tmp_path / "sitl"),
                 "--json"], timeout=240)
    assert sitl.returncode == 0, sitl.stderr
    result = json.loads(sitl.stdout)
    assert result["fsw"]["rate_hz"] == 200.0 and result["sim_time_s"] == 8.0, result
    assert result["log_sequence_gaps"] == 0, result
