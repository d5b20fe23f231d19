"""The ground-station endpoint of real processes (project issue 13; docs/ground-station.md): ``vfa-sim
serve`` and ``vfa-fsw run --gcs udp:127.0.0.1:PORT`` (``sitl.bench.processes.ProcessPair``, a session of
their own), pymavlink's ``mavutil`` as the ground station (system 255) listening on PORT, the way
QGroundControl or MAVProxy listen on 14550.

- real time (x4), unsigned with ``--gcs-unsigned-loopback-commands``: the heartbeat (fixed wing,
  custom_mode = the controller mode), PARAM_SET AZ_CMD -1 -> PARAM_VALUE -1, then the NAMED_VALUE_FLOAT
  ``AZ`` follows to -1; PARAM_SET AZ_CMD 7 -> the unchanged value and a STATUSTEXT with the reason; the
  list; POWEROFF at the end; the summary's ``gcs`` counters; the warning;
- keyed (``VFA_GCS_MAVLINK_KEY``): an unsigned PARAM_SET is refused (the unchanged value and a
  STATUSTEXT saying why), a signed one accepted;
- lockstep: a run with the endpoint flies bit for bit the run without it, and the telemetry comes at
  10 Hz of simulation time exactly;
- ``vfa-sitl up`` (issue 25, item 1): signed by default with a key made of a passphrase it writes
  (mode 0600) beside ``ground.env``; an unsigned PARAM_SET (the issue's CTRL_MODE baseline) refused
  with a STATUSTEXT, one signed with the SHA-256 of the written passphrase (MAVProxy's key) accepted;
  ``--gcs-unsigned-loopback``: unsigned, commands from loopback, with the warning.

Loopback only, every test its own ports, every wait bounded.
"""

from __future__ import annotations

import hashlib
import json
import secrets
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from fsw.gcs import UNSIGNED_LOOPBACK_WARNING
from proto.generated import vfa_mavlink, vfa_pb2
from proto.topics import COMMAND_ACK_KEY
from sitl.bench.processes import ProcessPair

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

RUN_TIMEOUT_S = 45.0
START_TIMEOUT_S = 30.0   # the flight software's start (imports, the compiled kernels loaded)
REAL32 = vfa_mavlink.MAV_PARAM_TYPE_REAL32
SCENARIO = textwrap.dedent("""
    [scenario]
    name = "gcs"
    duration_s = {duration}
    controller = "rd2"
    [trim]
    eta_deg = 10.0
    [actuator]
    time_constant_s = 1.0
    [uncertainty]
    preset = "none"
    [simulation]
    control_rate_hz = 100.0
    internal_step_s = 0.01
""")


def _scenario(tmp_path: Path, duration_s: float) -> Path:
    path = tmp_path / "gcs.toml"
    path.write_text(SCENARIO.format(duration=duration_s))
    return path


@contextmanager
def _ground_station(monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    """pymavlink's mavutil listening on a free loopback port as system 255 (MAVLink 2, common dialect)."""
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil

    connection = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                            dialect="common")
    try:
        yield connection
    finally:
        connection.close()


def _port(connection: Any) -> int:
    return connection.port.getsockname()[1]


class _Seen:
    """Every message the ground station received, by type, read until a condition holds."""

    def __init__(self, connection: Any) -> None:
        self.connection = connection
        self.messages: list[Any] = []

    def until(self, accept: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            wait_s = min(0.2, max(0.01, deadline - time.monotonic()))
            message = self.connection.recv_match(blocking=True, timeout=wait_s)
            if message is None or message.get_type() == "BAD_DATA":
                continue
            self.messages.append(message)
            if accept(message):
                return message
        raise AssertionError(f"no {what} within {timeout_s:g} s; last seen: "
                             f"{[m.get_type() for m in self.messages[-10:]]}")

    def of(self, kind: str, name: str | None = None) -> list[Any]:
        return [m for m in self.messages if m.get_type() == kind and (name is None or getattr(m, "name", "") == name)]

    def statustexts(self) -> list[str]:
        """The logical STATUSTEXTs (chunks joined)."""
        texts, chunks = [], {}
        for message in self.of("STATUSTEXT"):
            if message.id == 0:
                texts.append(message.text)
                continue
            chunks.setdefault(message.id, []).append(message)
            if len(message.text) < 50:
                texts.append("".join(m.text for m in sorted(chunks.pop(message.id), key=lambda m: m.chunk_seq)))
        return texts


def _is(kind: str, **fields: Any) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == kind and all(getattr(m, key) == value for key, value in fields.items())


def _failure(pair: ProcessPair, codes: Any) -> str:
    return f"exit codes {codes}\n--- sim:\n{pair.stderr('sim')}\n--- fsw:\n{pair.stderr('fsw')}"


def test_a_ground_station_sees_the_vehicle_and_commands_az_through_the_parameters(
        tmp_path: Path, small_gain_table_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with _ground_station(monkeypatch) as gcs:
        seen, port = _Seen(gcs), _port(gcs)
        pair = ProcessPair(_scenario(tmp_path, 24.0), small_gain_table_path, tmp_path / "run", lockstep=False,
                           speedup=4.0, fsw_args=["--eta-cmd", "10", "--gcs", f"udp:127.0.0.1:{port}",
                                                  "--gcs-unsigned-loopback-commands"])
        acks: list[vfa_pb2.CommandAck] = []
        with pair, pair.observer() as session:
            subscriber = session.declare_subscriber(
                COMMAND_ACK_KEY, lambda sample: acks.append(vfa_pb2.CommandAck.FromString(sample.payload.to_bytes())))
            pair.start_fsw()
            waiting = seen.until(_is("HEARTBEAT"), START_TIMEOUT_S, "HEARTBEAT while waiting for the simulator")
            assert (waiting.type, waiting.autopilot) == (vfa_mavlink.MAV_TYPE_FIXED_WING,
                                                         vfa_mavlink.MAV_AUTOPILOT_GENERIC)
            assert waiting.base_mode & vfa_mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert (waiting.custom_mode, waiting.system_status) == (2, vfa_mavlink.MAV_STATE_STANDBY)   # rd2
            assert (waiting.get_srcSystem(), waiting.get_srcComponent()) == (1, 1)
            pair.start_sim()
            seen.until(_is("HEARTBEAT", system_status=vfa_mavlink.MAV_STATE_ACTIVE), START_TIMEOUT_S, "ACTIVE")

            gcs.mav.param_set_send(1, 1, b"AZ_CMD", -1.0, REAL32)
            answer = seen.until(_is("PARAM_VALUE", param_id="AZ_CMD"), 5.0, "PARAM_VALUE AZ_CMD")
            assert (answer.param_value, answer.param_type, answer.param_count, answer.param_index) == (-1.0, REAL32,
                                                                                                       3, 0)
            applied = seen.until(_is("NAMED_VALUE_FLOAT", name="AZ_CMD", value=-1.0), 5.0, "AZ_CMD -1 applied")

            gcs.mav.param_set_send(1, 1, b"AZ_CMD", 7.0, REAL32)
            refused = seen.until(_is("PARAM_VALUE", param_id="AZ_CMD"), 5.0, "PARAM_VALUE after AZ_CMD 7")
            assert refused.param_value == -1.0   # unchanged
            seen.until(lambda m: any("rejected" in text for text in seen.statustexts()), 5.0, "the rejection")

            gcs.mav.param_request_list_send(1, 0)
            seen.until(_is("PARAM_VALUE", param_id="CTRL_MODE"), 5.0, "the parameter list")
            seen.until(_is("HEARTBEAT", system_status=vfa_mavlink.MAV_STATE_POWEROFF), RUN_TIMEOUT_S, "POWEROFF")
            codes = pair.wait(RUN_TIMEOUT_S)
            subscriber.undeclare()
        assert codes == (0, 0), _failure(pair, codes)
    # the acknowledgements are on vfa/fsw/command_ack as for a Zenoh command
    assert [(a.accepted, a.command.channel, a.command.value, a.command.origin) for a in acks] == [
        (True, "az", -1.0, "gcs"), (False, "az", 7.0, "gcs")]
    assert acks[1].reason == "value: A_z command 7 ft/s^2 outside [-2.5, 2.5] ft/s^2"

    assert [(m.param_id, m.param_value, m.param_index) for m in seen.of("PARAM_VALUE")][-3:] == [
        ("AZ_CMD", -1.0, 0), ("ETA_CMD_DEG", 10.0, 1), ("CTRL_MODE", 2.0, 2)]
    texts = seen.statustexts()
    assert "PARAM_SET AZ_CMD 7 rejected: value: A_z command 7 ft/s^2 outside [-2.5, 2.5] ft/s^2" in texts
    assert "command.applied: command 1: A_z command -1 ft/s^2" in texts
    assert any(text.startswith("run.start: flying with the simulator") for text in texts)
    assert any(text.startswith("run.end: the simulator ended the run") for text in texts)
    # A_z follows the command: the mean of the last second of the run is within 0.3 of -1
    az = [(m.time_boot_ms, m.value) for m in seen.of("NAMED_VALUE_FLOAT", "AZ")]
    end_ms = az[-1][0]
    assert end_ms - applied.time_boot_ms >= 10_000, (applied.time_boot_ms, end_ms)   # >= 10 s of flight after it
    last_second = [value for t, value in az if t > end_ms - 1000]
    assert len(last_second) >= 5
    assert abs(sum(last_second) / len(last_second) + 1.0) < 0.3, last_second
    attitude = seen.of("ATTITUDE")
    assert attitude and all(m.pitch == 0.0 and m.roll == 0.0 for m in attitude)

    _, fsw = pair.summaries()
    counters = fsw["gcs"]
    assert counters["params_set_accepted"] == 1 and counters["params_set_rejected"] == 1
    assert counters["param_requests"] == 1 and counters["received"] == 3
    assert counters["malformed"] == counters["ignored_foreign_sysid"] == counters["handling_errors"] == 0
    assert not counters["signing"] and counters["address"] == f"udp:127.0.0.1:{port}"
    assert counters["commands"] == "unsigned_loopback" and counters["unsigned_commands_refused"] == 0
    assert fsw["commands_accepted"] == 1 and fsw["commands_rejected"] == 1 and fsw["commands_applied"] == 1
    assert f"vfa-fsw run: {UNSIGNED_LOOPBACK_WARNING}" in pair.stderr("fsw")


def test_with_a_gcs_key_only_signed_parameter_commands_are_accepted(
        tmp_path: Path, small_gain_table_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    key = secrets.token_bytes(32)
    monkeypatch.setenv("VFA_GCS_MAVLINK_KEY", key.hex())   # ProcessPair passes it on to the flight software
    with _ground_station(monkeypatch) as gcs:
        seen = _Seen(gcs)
        pair = ProcessPair(_scenario(tmp_path, 2.0), small_gain_table_path, tmp_path / "run", lockstep=True,
                           fsw_args=["--eta-cmd", "10", "--gcs", f"udp:127.0.0.1:{_port(gcs)}"])
        with pair:
            pair.start_fsw()   # the flight software waits for the simulator: the GCS talks to it meanwhile
            seen.until(_is("HEARTBEAT"), START_TIMEOUT_S, "HEARTBEAT")
            gcs.mav.param_set_send(1, 1, b"AZ_CMD", -1.0, REAL32)   # unsigned: refused, and told why
            refused = seen.until(_is("PARAM_VALUE", param_id="AZ_CMD"), 5.0, "PARAM_VALUE of the unsigned PARAM_SET")
            assert refused.param_value == 0.0
            seen.until(lambda m: any(t.startswith("PARAM_SET AZ_CMD -1 refused: not signed with this vehicle's")
                                     for t in seen.statustexts()), 5.0, "the refusal's STATUSTEXT")
            gcs.setup_signing(key, sign_outgoing=True)   # from now on our packets are checked with the key too
            gcs.mav.param_set_send(1, 1, b"AZ_CMD", -1.0, REAL32)
            answer = seen.until(_is("PARAM_VALUE", param_id="AZ_CMD"), 5.0, "PARAM_VALUE of the signed PARAM_SET")
            assert answer.param_value == -1.0
            assert answer.get_signed() and gcs.mav.signing.goodsig_count > 0 and gcs.mav.signing.badsig_count == 0
            pair.start_sim()
            codes = pair.wait(RUN_TIMEOUT_S)
        assert codes == (0, 0), _failure(pair, codes)
    _, fsw = pair.summaries()
    counters = fsw["gcs"]
    assert counters["signing"] and counters["unsigned_dropped"] == 1 and counters["bad_signature_dropped"] == 0
    assert counters["unsigned_commands_refused"] == 1 and counters["commands"] == "signed"
    assert counters["params_set_accepted"] == 1 and fsw["commands_applied"] == 1
    assert "VFA_GCS_MAVLINK_KEY is not set" not in pair.stderr("fsw")


def test_in_lockstep_the_endpoint_changes_nothing_and_streams_at_10_hz_of_simulation_time(
        tmp_path: Path, small_gain_table_path: Path) -> None:
    scenario = _scenario(tmp_path, 3.0)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # a silent ground station: reads after the run
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    listener.bind(("127.0.0.1", 0))
    hashes = {}
    try:
        for name, extra in (("without", []), ("with", ["--gcs", f"udp:127.0.0.1:{listener.getsockname()[1]}"])):
            pair = ProcessPair(scenario, small_gain_table_path, tmp_path / name, lockstep=True,
                               fsw_args=["--eta-cmd", "10", "--az-cmd", "-1", *extra])
            with pair:
                pair.start()
                codes = pair.wait(RUN_TIMEOUT_S)
            assert codes == (0, 0), _failure(pair, codes)
            sim, fsw = pair.summaries()
            assert sim["completed"] and fsw["steps"] == 301
            hashes[name] = sim["trajectory_sha256"]
        parser = vfa_mavlink.MAVLink(None)
        messages = []
        listener.settimeout(0.2)
        while True:
            try:
                messages += parser.parse_buffer(listener.recv(65_535)) or []
            except TimeoutError:
                break
    finally:
        listener.close()
    assert hashes["with"] == hashes["without"]
    assert fsw["gcs"]["sent"] == len(messages) and fsw["gcs"]["send_failed"] == 0
    attitude_ms = [m.time_boot_ms for m in messages if m.get_type() == "ATTITUDE"]
    assert attitude_ms == list(range(0, 3001, 100))   # every 10th step of 301, by simulation time
    az_cmd = [m.value for m in messages if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "AZ_CMD"]
    assert len(az_cmd) == 31 and set(az_cmd) == {-1.0}


# -- vfa-sitl up (issue 25, item 1) -----------------------------------------------------------------

UP_START_TIMEOUT_S = 120.0   # router, logger and both processes on a loaded 2-core machine
UP_STOP_TIMEOUT_S = 90.0


def _signed_frame(message: Any) -> bool:
    """Whether ``message`` came in a signed MAVLink 2 frame (its incompat_flags' MAVLINK_IFLAG_SIGNED; a
    receiver without the key parses it without checking, ``get_signed()`` is then False)."""
    frame = bytes(message.get_msgbuf())
    return frame[0] == vfa_mavlink.PROTOCOL_MARKER_V2 and bool(frame[2] & vfa_mavlink.MAVLINK_IFLAG_SIGNED)


def _start_up(tmp_path: Path, gains: Path, port: int, *extra: str) -> subprocess.Popen:
    """`vfa-sitl up` (its default scenario, real time) streaming to our ground station on ``port``; no
    Foxglove view; ended by SIGINT (``--duration`` is a bound)."""
    return subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--gains", str(gains), "--duration", "240",
                             "--out", str(tmp_path / "up"), "--no-live", "--json", "--gcs", f"udp:127.0.0.1:{port}",
                             *extra], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _stop_up(up: subprocess.Popen) -> tuple[dict[str, Any], str]:
    """SIGINT, then the summary JSON (the last line of stdout) and stderr."""
    if up.poll() is None:
        up.send_signal(signal.SIGINT)
    try:
        out, err = up.communicate(timeout=UP_STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        up.kill()
        out, err = up.communicate()
        raise AssertionError(f"vfa-sitl up did not stop on SIGINT: {err[-3000:]}") from None
    lines = out.strip().splitlines()
    assert lines, f"no summary; exit {up.returncode}; stderr: {err[-3000:]}"
    return json.loads(lines[-1]), err


def _waiting_for(up: subprocess.Popen, seen: _Seen, accept: Callable[[Any], bool], timeout_s: float,
                 what: str) -> Any:
    try:
        return seen.until(accept, timeout_s, what)
    except AssertionError:
        if up.poll() is not None:
            raise AssertionError(f"vfa-sitl up exited with {up.returncode}: {up.stderr.read()[-3000:]}") from None
        raise


def test_up_signs_the_ground_station_link_with_a_passphrase_it_writes_and_refuses_unsigned_commands(
        tmp_path: Path, small_gain_table_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("VFA_GCS_MAVLINK_KEY", raising=False)
    out = tmp_path / "up"
    passphrase_file, script = out / "gcs-signing.passphrase", out / "gcs-signing.mavproxy"
    with _ground_station(monkeypatch) as gcs:
        seen, port = _Seen(gcs), _port(gcs)
        up = _start_up(tmp_path, small_gain_table_path, port)
        try:
            heartbeat = _waiting_for(up, seen, _is("HEARTBEAT"), UP_START_TIMEOUT_S, "the flight software's HEARTBEAT")
            assert _signed_frame(heartbeat)
            # written before the flight software starts, for the owner only
            assert passphrase_file.stat().st_mode & 0o777 == 0o600 and script.stat().st_mode & 0o777 == 0o600
            passphrase = passphrase_file.read_text().strip()
            # the reproduction: an unsigned PARAM_SET switching CTRL_MODE to baseline
            gcs.mav.param_set_send(1, 1, b"CTRL_MODE", 0.0, REAL32)
            refused = _waiting_for(up, seen, _is("PARAM_VALUE", param_id="CTRL_MODE"), 10.0,
                                   "the refusal's PARAM_VALUE")
            assert refused.param_value == heartbeat.custom_mode != 0   # unchanged (rd2), not baseline
            seen.until(lambda m: any(t.startswith("PARAM_SET CTRL_MODE 0 refused: not signed with this vehicle's")
                                     for t in seen.statustexts()), 10.0, "the refusal's STATUSTEXT")
            # signed with the key MAVProxy makes of the passphrase (`signing key PASSPHRASE`): accepted
            gcs.setup_signing(hashlib.sha256(passphrase.encode("ascii")).digest(), sign_outgoing=True)
            gcs.mav.param_set_send(1, 1, b"AZ_CMD", -0.5, REAL32)
            accepted = _waiting_for(up, seen, _is("PARAM_VALUE", param_id="AZ_CMD", param_value=-0.5), 10.0,
                                    "PARAM_VALUE AZ_CMD -0.5")
            assert accepted.get_signed() and gcs.mav.signing.badsig_count == 0
            _waiting_for(up, seen, lambda m: any(t.startswith("command.applied:") and "A_z command -0.5" in t
                                                 for t in seen.statustexts()), 60.0, "the command applied")
        finally:
            result, err = _stop_up(up)
    assert result["ended_by"].startswith("signal SIGINT"), result
    assert result["exit_codes"] == [0, 0], err[-3000:]
    assert (result["gcs"], result["gcs_signing"], result["gcs_commands"]) == (f"udp:127.0.0.1:{port}", True, "signed")
    assert result["gcs_passphrase_file"] == str(passphrase_file) and result["gcs_mavproxy_script"] == str(script)
    assert not result["gcs_key_given"] and not passphrase_file.exists() and not script.exists()   # removed at the end
    assert f"MAVProxy: `mavproxy.py --master=udpin:127.0.0.1:{port} --cmd='script {script}'`" in err
    assert str(passphrase_file) in err and passphrase not in err
    fsw = json.loads((out / "processes" / "fsw-summary.json").read_text())
    counters = fsw["gcs"]
    assert counters["signing"] and counters["commands"] == "signed"
    assert counters["unsigned_dropped"] == 1 and counters["unsigned_commands_refused"] == 1
    assert counters["params_set_accepted"] == 1 and counters["bad_signature_dropped"] == 0
    assert fsw["commands_accepted"] == 1 and fsw["commands_applied"] == 1


def test_up_with_gcs_unsigned_loopback_accepts_unsigned_commands_from_loopback_and_warns(
        tmp_path: Path, small_gain_table_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VFA_GCS_MAVLINK_KEY", secrets.token_hex(32))   # inherited: the flag removes it
    out = tmp_path / "up"
    with _ground_station(monkeypatch) as gcs:
        seen, port = _Seen(gcs), _port(gcs)
        up = _start_up(tmp_path, small_gain_table_path, port, "--gcs-unsigned-loopback")
        try:
            heartbeat = _waiting_for(up, seen, _is("HEARTBEAT"), UP_START_TIMEOUT_S, "the flight software's HEARTBEAT")
            assert not _signed_frame(heartbeat) and not list(out.glob("gcs-signing.*"))
            gcs.mav.param_set_send(1, 1, b"AZ_CMD", -0.5, REAL32)
            _waiting_for(up, seen, _is("PARAM_VALUE", param_id="AZ_CMD", param_value=-0.5), 10.0,
                         "PARAM_VALUE AZ_CMD -0.5")
            # flown: the simulator is up too (stopped while it still starts, it has no summary to check the log by)
            _waiting_for(up, seen, lambda m: any(t.startswith("command.applied:") and "A_z command -0.5" in t
                                                 for t in seen.statustexts()), 60.0, "the command applied")
        finally:
            result, err = _stop_up(up)
    assert result["exit_codes"] == [0, 0], err[-3000:]
    assert result["ok"], result
    assert (result["gcs_signing"], result["gcs_commands"], result["gcs_passphrase_file"]) == (
        False, "unsigned_loopback", None)
    assert f"vfa-sitl up: warning: MAVLink ground station: the flight software streams to udp:127.0.0.1:{port}, " \
           "unsigned (--gcs-unsigned-loopback)" in err
    assert f"vfa-fsw run: {UNSIGNED_LOOPBACK_WARNING}" in (out / "processes" / "fsw.stderr").read_text()
    counters = json.loads((out / "processes" / "fsw-summary.json").read_text())["gcs"]
    assert not counters["signing"] and counters["commands"] == "unsigned_loopback"
    assert counters["params_set_accepted"] == 1 and counters["unsigned_commands_refused"] == 0
