"""Liveness of the SITL processes, both ways, lockstep and real time (project issue 10, "Liveness";
docs/sitl-processes.md, "Signing and liveness").

Real processes (``sitl.bench.processes.ProcessPair``), real loopback sockets; every wait is bounded.
Readiness is the flight software's ``vfa/fsw/status`` (``link_up``, simulation time moving), asked
through the pair's Zenoh session (``ProcessPair.observer``).

- ``kill -9`` of the flight software mid-run: the simulator ends within ``--peer-timeout`` (plus
  the time to close), exit ``EXIT_PEER_LOST``, ``peer_lost`` and an ``end_reason`` "peer lost: ..."
  in its summary (it used to re-send forever in lockstep and fly open loop in real time);
- ``kill -9`` of the simulator: the flight software enters the failsafe, then ends the same way;
- a slow but alive peer (lockstep paced to one sample per 2.5 s, longer than the timeout) is never
  declared lost: the heartbeats keep both sides hearing each other;
- the normal end is not a lost peer, also unsigned (``--insecure``): the flight software ends on
  END_OF_RUN, and on the simulator's POWEROFF followed by its silence (SIGTERM on the simulator).
"""

from __future__ import annotations

import json
import signal
import subprocess
import textwrap
import time
from pathlib import Path

import pytest

from ground.command_client import query_status
from proto.exit_codes import EXIT_OK, EXIT_PEER_LOST
from sitl.bench.processes import ProcessPair

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

PEER_TIMEOUT_S = 1.0
EXIT_MARGIN_S = 8.0       # after the timeout: failsafe periods, closing Zenoh, writing the summary
FLYING_BEFORE_KILL_S = 1.0   # simulation seconds flown before a process is killed
START_TIMEOUT_S = 30.0
RUN_TIMEOUT_S = 60.0


def _scenario(tmp_path: Path, duration_s: float) -> Path:
    path = tmp_path / f"liveness-{duration_s:g}s.toml"
    path.write_text(textwrap.dedent(f"""
        [scenario]
        name = "liveness"
        duration_s = {duration_s}
        [trim]
        eta_deg = 10.0
        [uncertainty]
        preset = "seed"
        [simulation]
        control_rate_hz = 100.0
    """))
    return path


def _pair(tmp_path: Path, gains: Path, lockstep: bool, duration_s: float = 120.0, **options) -> ProcessPair:
    # lockstep paced at real time, so that the run is still going when a process is killed
    speedup = options.pop("speedup", 1.0 if lockstep else None)
    return ProcessPair(_scenario(tmp_path, duration_s), gains, tmp_path / "run", lockstep=lockstep, speedup=speedup,
                       peer_timeout_s=PEER_TIMEOUT_S, fsw_args=["--eta-cmd", "10"], **options)


def _start_and_fly(pair: ProcessPair, sim_seconds: float = FLYING_BEFORE_KILL_S) -> None:
    """Start both and wait (bounded) until the flight software reports the link up and has flown
    ``sim_seconds`` of simulation time; fail with their stderr if one exits or it takes too long."""
    pair.start()
    deadline = time.monotonic() + START_TIMEOUT_S
    with pair.observer() as session:
        while time.monotonic() < deadline:
            _run_for(pair, 0.1)
            try:
                status = query_status(session, timeout_s=2.0)
            except Exception:  # noqa: BLE001 - not answering yet
                continue
            if status.link_up and status.sim_time_us >= sim_seconds * 1e6:
                return
    raise AssertionError(f"not flying {sim_seconds:g} s within {START_TIMEOUT_S:g} s\n--- sim:\n"
                         f"{pair.stderr('sim')}\n--- fsw:\n{pair.stderr('fsw')}")


def _run_for(pair: ProcessPair, seconds: float) -> None:
    """Let both run ``seconds``; fail with their stderr if one exits meanwhile."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for name, process in (("sim", pair.sim), ("fsw", pair.fsw)):
            if process.poll() is not None:
                raise AssertionError(f"{name} exited {process.returncode} early\n--- sim:\n{pair.stderr('sim')}\n"
                                     f"--- fsw:\n{pair.stderr('fsw')}")
        time.sleep(0.05)


def _kill_and_wait(victim: subprocess.Popen, survivor: subprocess.Popen) -> tuple[int | None, float]:
    """SIGKILL ``victim``; the survivor's exit code (None: still running) and how long it took."""
    victim.send_signal(signal.SIGKILL)
    victim.wait(timeout=10.0)
    killed = time.monotonic()
    try:
        code = survivor.wait(timeout=PEER_TIMEOUT_S + EXIT_MARGIN_S)
    except subprocess.TimeoutExpired:
        code = None
    return code, time.monotonic() - killed


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_a_killed_flight_software_ends_the_simulator_with_peer_lost(tmp_path: Path, small_gain_table_path: Path,
                                                                    lockstep: bool) -> None:
    pair = _pair(tmp_path, small_gain_table_path, lockstep)
    with pair:
        _start_and_fly(pair)
        code, took_s = _kill_and_wait(pair.fsw, pair.sim)
    assert code == EXIT_PEER_LOST, f"vfa-sim exit {code} after {took_s:.1f} s\n{pair.stderr('sim')}"
    assert took_s < PEER_TIMEOUT_S + EXIT_MARGIN_S
    sim = json.loads(pair.sim_summary_path.read_text())
    assert sim["peer_lost"] is True and not sim["completed"]
    assert sim["end_reason"].startswith("peer lost: nothing accepted from the flight software"), sim["end_reason"]
    assert 0.5 < sim["sim_time_s"] < 120.0          # it was mid-run
    assert sim["signing"] is True
    assert "peer lost" in pair.stderr("sim")


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_a_killed_simulator_makes_the_flight_software_failsafe_then_end_with_peer_lost(
        tmp_path: Path, small_gain_table_path: Path, lockstep: bool) -> None:
    pair = _pair(tmp_path, small_gain_table_path, lockstep)
    with pair:
        _start_and_fly(pair)
        code, took_s = _kill_and_wait(pair.sim, pair.fsw)
    assert code == EXIT_PEER_LOST, f"vfa-fsw exit {code} after {took_s:.1f} s\n{pair.stderr('fsw')}"
    fsw = json.loads(pair.fsw_summary_path.read_text())
    assert fsw["peer_lost"] is True
    assert fsw["end_reason"].startswith("peer lost: nothing accepted from the simulator"), fsw["end_reason"]
    assert fsw["failsafe_at_end"] is True and fsw["failsafe_entries"] >= 1
    assert fsw["steps"] > 50                          # it was flying
    assert "peer lost" in pair.stderr("fsw")


def test_a_slow_but_alive_simulator_is_not_a_lost_peer(tmp_path: Path, small_gain_table_path: Path) -> None:
    """Lockstep paced to one sample per 2.5 s of wall time (speedup 0.004), 2.5 peer timeouts: only
    the heartbeats cross the link between samples, and neither side gives up."""
    pair = _pair(tmp_path, small_gain_table_path, lockstep=True, speedup=0.004)
    with pair:
        _start_and_fly(pair, sim_seconds=0.0)
        _run_for(pair, 4 * PEER_TIMEOUT_S + 4.0)   # fails if either exits (e.g. 4, peer lost)
        pair.sim.send_signal(signal.SIGINT)
        assert pair.sim.wait(timeout=10.0) == EXIT_OK, pair.stderr("sim")
        assert pair.fsw.wait(timeout=10.0) == EXIT_OK, pair.stderr("fsw")
    sim, fsw = pair.summaries()
    assert not sim["peer_lost"] and not fsw["peer_lost"]
    assert fsw["end_reason"].startswith("the simulator ended the run (HEARTBEAT POWEROFF"), fsw["end_reason"]


def test_unsigned_the_normal_end_is_not_a_lost_peer(tmp_path: Path, small_gain_table_path: Path) -> None:
    """``--insecure``: the flight software does not take a POWEROFF heartbeat as the end by itself;
    it ends on the END_OF_RUN sample (lockstep), exit 0 on both sides."""
    pair = _pair(tmp_path, small_gain_table_path, lockstep=True, duration_s=1.0, speedup=None, insecure=True)
    with pair:
        pair.start()
        codes = pair.wait(RUN_TIMEOUT_S)
    assert codes == (EXIT_OK, EXIT_OK), f"{codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, fsw = pair.summaries()
    assert sim["completed"] and not sim["signing"] and not fsw["signing"]
    assert fsw["end_reason"] == "the simulator ended the run (END_OF_RUN)"
    assert not fsw["peer_lost"] and not sim["peer_lost"]
    for name in ("sim", "fsw"):
        assert "warning: --insecure" in pair.stderr(name)


def test_unsigned_a_stopped_simulator_ends_the_flight_software_by_poweroff_then_silence(
        tmp_path: Path, small_gain_table_path: Path) -> None:
    pair = _pair(tmp_path, small_gain_table_path, lockstep=True, insecure=True)
    with pair:
        _start_and_fly(pair)
        pair.sim.send_signal(signal.SIGTERM)
        assert pair.sim.wait(timeout=10.0) == EXIT_OK, pair.stderr("sim")
        code = pair.fsw.wait(timeout=PEER_TIMEOUT_S + EXIT_MARGIN_S)
    assert code == EXIT_OK, pair.stderr("fsw")
    fsw = json.loads(pair.fsw_summary_path.read_text())
    assert not fsw["peer_lost"] and fsw["poweroff_ignored"] >= 1
    assert fsw["end_reason"].startswith("the simulator ended the run (HEARTBEAT POWEROFF, then silent"), \
        fsw["end_reason"]
