"""Failure behaviour of the SITL processes (spec sitl.md, "Failure behaviour"; docs/sitl-processes.md).

Real processes (``vfa-sim serve``, ``vfa-fsw run``), real loopback sockets on free ports, real Zenoh
sessions; every wait is bounded.

- no sensor data for a few periods (a ``link_drop`` fault): failsafe within the watchdog's periods,
  trim surfaces, adaptation frozen, said on ``vfa/fsw/control`` and ``vfa/fsw/event``; recovery when
  the samples return; lockstep and real time;
- malformed, truncated, replayed, foreign, unsigned and badly signed MAVLink datagrams sent to the
  simulator's and the flight software's sockets: dropped, counted by reason, the run completes
  with the same trajectory as an undisturbed one;
- a bad gain table, scenario, flag, signing key, or a simulator at another rate: refused at start,
  non-zero exit, a message naming the field.
"""

from __future__ import annotations

import json
import secrets
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from ground.command_client import query_status
from proto.generated import vfa_pb2
from proto.topics import CONTROL_KEY, FSW_EVENT_KEY
from sitl.bench.attack_frames import (
    FOREIGN_SYSTEM_ID,
    FSW_RECEIVER,
    SIM_RECEIVER,
    LinkRole,
    frame_sender,
    heartbeat_frame,
    recorded_frames,
)
from sitl.bench.processes import ProcessPair

pytestmark = pytest.mark.sitl

RUN_TIMEOUT_S = 60.0
REFUSAL_TIMEOUT_S = 30.0
FAILSAFE_PERIODS = 5


def _scenario(tmp_path: Path, name: str, duration_s: float, faults: str = "", rate_hz: float = 100.0) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(f"""
        [scenario]
        name = "{name}"
        duration_s = {duration_s}
        [trim]
        eta_deg = 10.0
        [uncertainty]
        preset = "seed"
        [simulation]
        control_rate_hz = {rate_hz}
    """) + textwrap.dedent(faults))
    return path


LINK_DROP = """
    [[faults]]
    time_s = 1.0
    kind = "link_drop"
    duration_s = 0.5
"""


class _Recorder:
    """Keeps the decoded samples of one key expression (Zenoh callback thread)."""

    def __init__(self, message_type: type) -> None:
        self.message_type = message_type
        self.messages: list = []
        self._lock = threading.Lock()

    def __call__(self, sample) -> None:
        message = self.message_type.FromString(sample.payload.to_bytes())
        with self._lock:
            self.messages.append(message)

    def snapshot(self) -> list:
        with self._lock:
            return list(self.messages)


def _wait_link_up(session, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if query_status(session, timeout_s=5.0).link_up:
            return
        time.sleep(0.05)
    raise AssertionError(f"the flight software's link did not come up within {timeout_s:g} s")


# -- sensor loss -----------------------------------------------------------------------------

@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_sensor_loss_enters_failsafe_within_the_watchdog_periods_and_recovers(
        tmp_path: Path, small_gain_table_path: Path, lockstep: bool) -> None:
    scenario = _scenario(tmp_path, "drop", 2.5, LINK_DROP)
    # lockstep at most 2x real time, so that the telemetry subscriber keeps up easily
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", lockstep=lockstep,
                       speedup=2.0 if lockstep else None,
                       fsw_args=["--eta-cmd", "10", "--failsafe-periods", str(FAILSAFE_PERIODS)])
    control, events = _Recorder(vfa_pb2.ControlTelemetry), _Recorder(vfa_pb2.Event)
    with pair, pair.observer() as session:
        subscribers = [session.declare_subscriber(CONTROL_KEY, control),
                       session.declare_subscriber(FSW_EVENT_KEY, events)]
        pair.start_fsw()
        query_status(session, timeout_s=20.0)  # readiness: the flight software answers status
        pair.start_sim()
        codes = pair.wait(RUN_TIMEOUT_S)
        time.sleep(0.3)  # the last telemetry in flight
        for subscriber in subscribers:
            subscriber.undeclare()
    assert codes == (0, 0), f"exit codes {codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, fsw = pair.summaries()
    assert sim["completed"], sim["end_reason"]
    assert sim["samples_withheld"] == 50
    assert not fsw["failsafe_at_end"]

    enter = [e for e in events.snapshot() if e.code == "failsafe.enter"]
    leave = [e for e in events.snapshot() if e.code == "failsafe.exit"]
    period_us = 10_000
    if lockstep:
        assert fsw["failsafe_entries"] == 1 and fsw["failsafe_exits"] == 1
        assert len(enter) == 1 and len(leave) == 1, [e.code for e in events.snapshot()]
        # the drop starts at t = 1.0 s: the 5th period without a sample is t = 1.04 s; samples return at 1.5 s
        assert enter[0].sim_time_us == 1_000_000 + (FAILSAFE_PERIODS - 1) * period_us
        assert leave[0].sim_time_us == 1_500_000
        assert fsw["steps_without_sample"] == 50 and sim["clock_ticks_sent"] == 50
    else:
        # Real time on a shared VM: a scheduling stall longer than the watchdog is a sensor loss too and
        # may add failsafe episodes of its own; the drop must cause exactly one that covers it.
        assert fsw["failsafe_entries"] == fsw["failsafe_exits"] >= 1
        window = 3 * FAILSAFE_PERIODS * period_us
        enter = [e for e in enter if 1_000_000 <= e.sim_time_us <= 1_000_000 + window]
        leave = [e for e in leave if 1_500_000 <= e.sim_time_us <= 1_500_000 + window]
        assert len(enter) == 1 and len(leave) == 1, [(e.code, e.sim_time_us) for e in events.snapshot()]

    telemetry = control.snapshot()
    in_failsafe = [m for m in telemetry if m.failsafe and enter[0].sim_time_us <= m.sim_time_us < leave[0].sim_time_us]
    assert in_failsafe, "no control telemetry in failsafe during the drop"
    for message in in_failsafe:
        assert message.adaptation_frozen and message.failsafe_reason.startswith("no sensor sample")
        assert message.missed_samples >= FAILSAFE_PERIODS
        assert list(message.u_cmd) == [0.0, 0.0]  # trim surfaces
    # recovered when data returned; in real time the flight software's own clock may also step at the
    # sample's time without it (two messages at leave time, the first still in failsafe): order by seq
    after = sorted((m for m in telemetry if m.sim_time_us >= leave[0].sim_time_us), key=lambda m: m.seq)
    recovered = [m for m in after if not m.failsafe]
    assert recovered and recovered[0].sim_time_us <= leave[0].sim_time_us + period_us
    assert after and not after[-1].failsafe
    if lockstep:
        assert not any(m.failsafe for m in after)


# -- hostile datagrams -----------------------------------------------------------------------

def _frames(key: bytes, role: LinkRole) -> dict[str, list[bytes]]:
    """Datagrams ``role``'s receiver, expecting its peer's packets, must drop, by the reason expected
    (``sitl.bench.attack_frames``)."""
    peer, link_id = role.peer_component_id, role.peer_link_id
    genuine = heartbeat_frame(*frame_sender(peer, key, link_id + 10))
    bad_crc = bytearray(genuine)
    bad_crc[12] ^= 0xFF
    # signed now, before the receiver starts: the first frame of a stream older than the receiver is
    # replayed (timestamps follow the wall clock, so setting an old one here would not stick)
    return {
        "malformed": [b"\x00" * 20 + b"not mavlink", genuine[: len(genuine) // 2], bytes(bad_crc)],
        "foreign": [heartbeat_frame(*frame_sender(peer, key, link_id, system_id=FOREIGN_SYSTEM_ID))],
        "unsigned": [heartbeat_frame(*frame_sender(peer, None, link_id))],
        "bad_signature": [heartbeat_frame(*frame_sender(peer, secrets.token_bytes(32), link_id))],
        "replayed": recorded_frames(key, role, 1)["replay_same_stream"],
    }


def test_malformed_truncated_replayed_and_foreign_datagrams_are_dropped_counted_and_change_nothing(
        tmp_path: Path, small_gain_table_path: Path) -> None:
    key_hex = secrets.token_hex(32)
    key = bytes.fromhex(key_hex)
    scenario = _scenario(tmp_path, "hostile", 2.0)

    clean = ProcessPair(scenario, small_gain_table_path, tmp_path / "clean", signing_key_hex=key_hex,
                        fsw_args=["--eta-cmd", "10"])
    with clean:
        clean.start()
        assert clean.wait(RUN_TIMEOUT_S) == (0, 0), clean.stderr("sim") + clean.stderr("fsw")
    clean_sim, _ = clean.summaries()

    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "hostile", signing_key_hex=key_hex, speedup=1.0,
                       fsw_args=["--eta-cmd", "10"])
    to_sim = _frames(key, SIM_RECEIVER)
    to_fsw = _frames(key, FSW_RECEIVER)
    with pair, pair.observer() as session, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        pair.start()
        _wait_link_up(session)
        for frames, port in ((to_sim, pair.link_port), (to_fsw, pair.fsw_bind_port)):
            for datagrams in frames.values():
                for datagram in datagrams:
                    attacker.sendto(datagram, ("127.0.0.1", port))
        codes = pair.wait(RUN_TIMEOUT_S)
    assert codes == (0, 0), f"exit codes {codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, fsw = pair.summaries()
    assert sim["completed"] and sim["final_answer_received"], sim["end_reason"]
    sim_dropped, fsw_dropped = sim["link_counters"]["dropped"], fsw["dropped"]
    for reason, datagrams in to_sim.items():
        assert sim_dropped[reason] == len(datagrams), (reason, sim_dropped)
    # the flight software hears its server's address only: everything from the attacker is foreign
    assert fsw_dropped["foreign"] == sum(len(datagrams) for datagrams in to_fsw.values()), fsw_dropped
    assert [fsw_dropped[reason] for reason in ("malformed", "unsigned", "bad_signature", "replayed")] == [0] * 4
    assert sim["trajectory_sha256"] == clean_sim["trajectory_sha256"]


def test_a_simulator_with_signing_drops_an_unsigned_flight_software(tmp_path: Path,
                                                                  small_gain_table_path: Path) -> None:
    scenario = _scenario(tmp_path, "unsigned", 1.0)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", connect_timeout_s=3.0)
    with pair:
        pair.insecure = True   # the flight software unsigned (--insecure, no key) ...
        pair.start_fsw()
        pair.insecure = False  # ... the simulator signed
        pair.start_sim()
        codes = pair.wait(REFUSAL_TIMEOUT_S, stop_on_failure=False)
    assert codes == (1, 1), f"{codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, _ = pair.summaries()
    assert sim["link_counters"]["dropped"]["unsigned"] >= 1
    assert "no flight software" in pair.stderr("sim") and "no simulator heard" in pair.stderr("fsw")


# -- refused at start ------------------------------------------------------------------------

def _run_cli(argv: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    import os

    environment = {k: v for k, v in os.environ.items() if k != "VFA_MAVLINK_KEY"}
    environment.update(env or {})
    return subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, env=environment,
                          timeout=REFUSAL_TIMEOUT_S, stdin=subprocess.DEVNULL)


def test_bad_gain_tables_are_refused_with_the_loaders_message(tmp_path: Path, small_gain_table_path: Path) -> None:
    document = json.loads(small_gain_table_path.read_text())
    del document["format_version"]
    missing = tmp_path / "missing-field.json"
    missing.write_text(json.dumps(document))
    tampered_document = json.loads(small_gain_table_path.read_text())
    tampered_document["points"][0]["eta_deg"] += 0.001
    tampered = tmp_path / "tampered.json"
    tampered.write_text(json.dumps(tampered_document))
    not_json = tmp_path / "not-json.json"
    not_json.write_text("{ not json")
    for path, field in ((missing, "format_version"), (tampered, "content_sha256"), (not_json, str(not_json))):
        result = _run_cli(["fsw.cli", "run", "--gains", str(path), "--link", "udp:127.0.0.1:9"])
        assert result.returncode == 2, result.stderr
        assert result.stderr.startswith("vfa-fsw run: error: --gains: ") and field in result.stderr, result.stderr
        assert result.stdout == ""


@pytest.mark.parametrize(("change", "field"), [
    (("eta_deg = 10.0", "eta_deg = 30.0"), "trim.eta_deg"),
    (("[simulation]", "[simulation]\nbogus = 1"), "simulation.bogus"),
    (("control_rate_hz = 100.0", "control_rate_hz = 300.0"), "simulation.control_rate_hz"),
    (("duration_s = 1.0", "duration_s = -1.0"), "scenario.duration_s"),
])
def test_bad_scenarios_are_refused_naming_the_field(tmp_path: Path, change: tuple[str, str], field: str) -> None:
    path = _scenario(tmp_path, "bad", 1.0)
    path.write_text(path.read_text().replace(*change))
    result = _run_cli(["simulator.cli", "serve", "--scenario", str(path), "--link", "udp:127.0.0.1:0"])
    assert result.returncode == 2 and field in result.stderr, result.stderr
    assert result.stderr.startswith("vfa-sim serve: error: ") and result.stdout == ""


def test_bad_flags_and_keys_are_refused_naming_them(tmp_path: Path, small_gain_table_path: Path) -> None:
    scenario = str(_scenario(tmp_path, "flags", 1.0))
    gains = str(small_gain_table_path)
    cases = [
        (["simulator.cli", "serve", "--scenario", scenario, "--link", "serial:/dev/ttyS0"], None, "--link"),
        (["simulator.cli", "serve", "--scenario", scenario, "--link", "udp:127.0.0.1:0"],
         {"VFA_MAVLINK_KEY": "abc"}, "VFA_MAVLINK_KEY"),
        (["fsw.cli", "run", "--gains", gains, "--link", "udp:127.0.0.1:9", "--rate", "300"], None, "--rate"),
        (["fsw.cli", "run", "--gains", gains, "--link", "udp:127.0.0.1:9", "--eta-cmd", "30"], None, "--eta-cmd"),
        (["fsw.cli", "run", "--gains", gains, "--link", "udp:127.0.0.1:9"], {"VFA_MAVLINK_KEY": "zz" * 32},
         "VFA_MAVLINK_KEY"),
    ]
    for argv, env, name in cases:
        result = _run_cli(argv, env)
        assert result.returncode == 2 and name in result.stderr, (argv, result.stderr)


def test_a_simulator_at_another_control_rate_is_refused(tmp_path: Path, small_gain_table_path: Path) -> None:
    scenario = _scenario(tmp_path, "rate", 1.0)
    pair = ProcessPair(scenario, small_gain_table_path, tmp_path / "run", fsw_args=["--rate", "50"],
                       fsw_rate_from_scenario=False)
    with pair:
        pair.start()
        deadline = time.monotonic() + REFUSAL_TIMEOUT_S
        while pair.fsw.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pair.fsw.poll() == 2, pair.stderr("fsw")
    assert "--rate" in pair.stderr("fsw") and "10000 us" in pair.stderr("fsw")
