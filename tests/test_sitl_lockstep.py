"""The SITL processes in lockstep fly exactly the in-process loop (docs/sitl-processes.md, "Determinism").

Real processes (``vfa-sim serve``, ``vfa-fsw run``), real loopback sockets and Zenoh sessions. The
sensors and the surface commands cross the link as float32 (MAVLink ``float``): the replica below
is the in-process loop of ``sitl/run/inprocess.py`` with that one rounding added, and it must give the
simulator's plant trajectory bit for bit (same sha256 over every state and command). Against the
float64 in-process loop itself the difference is the float32 rounding only (checked to be small).
"""

from __future__ import annotations

import hashlib
import math
import select
import signal
import socket
import struct
import textwrap
import threading
import time
from pathlib import Path

import pytest

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from ground.command_client import NoAnswerError, query_status, send_command
from proto.generated import vfa_pb2
from proto.scenario import load_scenario
from simulator.faults import FaultInjector
from simulator.scenario_plant import build_plant
from sitl.bench.processes import ProcessPair
from sitl.run.inprocess import run_inprocess

pytestmark = pytest.mark.sitl

RUN_TIMEOUT_S = 90.0
SCENARIO = textwrap.dedent("""
    [scenario]
    name = "determinism"
    duration_s = 4.0
    controller = "rd2"
    [trim]
    eta_deg = 10.0
    [actuator]
    time_constant_s = 4.0
    [uncertainty]
    preset = "seed"
    [sensors]
    noise_std = [0.001, 0.0005, 0.02]
    seed = 7
    [simulation]
    control_rate_hz = 100.0
    internal_step_s = 0.01
    [[commands]]
    time_s = 0.0
    eta_deg = 10.0
    [[commands]]
    time_s = 1.0
    az = -1.0
    [[faults]]
    time_s = 1.5
    kind = "sensor_freeze"
    duration_s = 0.3
    [[faults]]
    time_s = 2.5
    kind = "actuator_degradation"
    duration_s = 1.0
    effectiveness = [0.5, 0.8]
""")


def _float32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _replica(scenario_path: Path, points) -> tuple[str, list[float]]:
    """The in-process loop with the link's float32 rounding: (trajectory sha256, final plant state)."""
    scenario = load_scenario(scenario_path)
    plant = build_plant(scenario)
    faults = FaultInjector(scenario.faults)
    controller = FlightController(points, ControllerConfig(rate_hz=scenario.control_rate_hz, mode="rd2"))
    h = 1.0 / scenario.control_rate_hz
    n_steps = int(round(scenario.duration_s / h))
    az_cmd, eta_cmd = 0.0, math.radians(10.0)
    trajectory = hashlib.sha256()
    for k in range(n_steps + 1):
        t = k * h
        if t >= 1.0 - 1e-9:
            az_cmd = -1.0
        measurement = tuple(_float32(v) for v in faults.sample(plant, t).measurement)
        output = controller.step(Measurement(*measurement), Commands(az_cmd, eta_cmd, True))
        if k == n_steps:
            break
        command = [_float32(float(v)) for v in output.surfaces]
        plant.advance(command, h)
        trajectory.update(struct.pack("<9d5d", *plant.state, *command))
    return trajectory.hexdigest(), list(plant.state)


def test_lockstep_processes_fly_the_inprocess_loop_bit_for_bit(tmp_path: Path, small_gain_table_path: Path,
                                                                small_points) -> None:
    scenario_path = tmp_path / "determinism.toml"
    scenario_path.write_text(SCENARIO)
    pair = ProcessPair(scenario_path, small_gain_table_path, tmp_path / "run", lockstep=True,
                       fsw_args=["--eta-cmd", "10", "--az-cmd", "0"])
    with pair:
        pair.start_fsw()
        # Ground commands are timed by simulation time: queue them before the simulator starts.
        with pair.observer() as session:
            status = query_status(session, timeout_s=20.0)
            assert status.process == "vfa-fsw" and not status.link_up
            ack = send_command(session, vfa_pb2.Command(channel="az", value=-1.0, apply_at_sim_time_us=1_000_000,
                                                        origin="test"), timeout_s=10.0)
            assert ack.accepted, ack.reason
            assert ack.effective_sim_time_us == 1_000_000
        pair.start_sim()
        codes = pair.wait(RUN_TIMEOUT_S)
    assert codes == (0, 0), f"exit codes {codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
    sim, fsw = pair.summaries()
    assert sim["completed"] and sim["final_answer_received"], sim["end_reason"]
    assert fsw["steps"] == 401 and fsw["commands_applied"] == 1 and fsw["failsafe_entries"] == 0

    expected_hash, expected_state = _replica(scenario_path, small_points)
    assert sim["trajectory_sha256"] == expected_hash
    assert sim["final_state"] == expected_state

    # Against the float64 in-process loop the float32 rounding is all that differs.
    inprocess = run_inprocess(load_scenario(scenario_path), small_points)
    final_eta_inprocess = float(inprocess.trace["eta"][-1])
    assert abs(sim["final_state"][5] - final_eta_inprocess) < 1e-6


@pytest.mark.parametrize("transport", ["tcp"])
def test_lockstep_over_tcp_gives_the_same_trajectory_as_over_udp(tmp_path: Path, small_gain_table_path: Path,
                                                                  transport: str) -> None:
    scenario_path = tmp_path / "determinism.toml"
    scenario_path.write_text(SCENARIO.replace("duration_s = 4.0", "duration_s = 3.0"))
    hashes = []
    for link in ("udp", transport):
        pair = ProcessPair(scenario_path, small_gain_table_path, tmp_path / link, lockstep=True, transport=link,
                           fsw_args=["--eta-cmd", "10"])
        with pair:
            pair.start()
            codes = pair.wait(RUN_TIMEOUT_S)
        assert codes == (0, 0), f"{link}: exit codes {codes}\n{pair.stderr('sim')}\n{pair.stderr('fsw')}"
        sim, _ = pair.summaries()
        assert sim["completed"], sim["end_reason"]
        hashes.append(sim["trajectory_sha256"])
    assert hashes[0] == hashes[1]


class _LossyRelay:
    """A UDP relay between the flight software and the simulator that loses every ``drop_every``-th
    datagram in each direction (a real socket in the path, not a mock)."""

    def __init__(self, upstream_port: int, drop_every: int) -> None:
        self.downstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.downstream.bind(("127.0.0.1", 0))
        self.upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.upstream.bind(("127.0.0.1", 0))
        self.port = self.downstream.getsockname()[1]
        self.upstream_address = ("127.0.0.1", upstream_port)
        self.drop_every = drop_every
        self.forwarded = {"up": 0, "down": 0}
        self.dropped = {"up": 0, "down": 0}
        self._client: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self.downstream, self.upstream], [], [], 0.05)
            for sock in readable:
                data, source = sock.recvfrom(65535)
                direction = "up" if sock is self.downstream else "down"
                if direction == "up":
                    self._client = source
                count = self.forwarded[direction] + self.dropped[direction] + 1
                if count % self.drop_every == 0:
                    self.dropped[direction] += 1
                    continue
                self.forwarded[direction] += 1
                if direction == "up":
                    self.upstream.sendto(data, self.upstream_address)
                elif self._client is not None:
                    self.downstream.sendto(data, self._client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.downstream.close()
        self.upstream.close()


def test_lost_datagrams_are_resent_and_change_neither_the_run_nor_its_end(tmp_path: Path,
                                                                         small_gain_table_path: Path) -> None:
    scenario_path = tmp_path / "determinism.toml"
    scenario_path.write_text(SCENARIO.replace("duration_s = 4.0", "duration_s = 3.0"))
    clean = ProcessPair(scenario_path, small_gain_table_path, tmp_path / "clean", fsw_args=["--eta-cmd", "10"])
    with clean:
        clean.start()
        assert clean.wait(RUN_TIMEOUT_S) == (0, 0), clean.stderr("sim") + clean.stderr("fsw")
    clean_sim, clean_fsw = clean.summaries()

    lossy = ProcessPair(scenario_path, small_gain_table_path, tmp_path / "lossy",
                        sim_args=["--resend-timeout", "0.02"], fsw_args=["--eta-cmd", "10"])
    relay = _LossyRelay(lossy.link_port, drop_every=37)
    try:
        with lossy:
            lossy.start_sim()
            # the flight software talks to the relay, the relay to the simulator
            lossy.link_port, simulator_port = relay.port, lossy.link_port
            lossy.start_fsw()
            codes = lossy.wait(RUN_TIMEOUT_S)
            lossy.link_port = simulator_port
    finally:
        relay.close()
    assert codes == (0, 0), f"exit codes {codes}\n{lossy.stderr('sim')}\n{lossy.stderr('fsw')}"
    assert relay.dropped["up"] > 5 and relay.dropped["down"] > 5
    sim, fsw = lossy.summaries()
    assert sim["completed"], sim["end_reason"]
    assert sim["resends"] >= relay.dropped["down"] // 2
    assert sim["duplicates"] + fsw["duplicates"] + fsw["resent_answers"] > 0
    assert fsw["steps"] == clean_fsw["steps"] == 301
    assert sim["trajectory_sha256"] == clean_sim["trajectory_sha256"]
    assert sim["final_state"] == clean_sim["final_state"]


def test_sigterm_ends_each_process_cleanly_with_its_summary(tmp_path: Path, small_gain_table_path: Path) -> None:
    scenario_path = tmp_path / "long.toml"
    scenario_path.write_text(SCENARIO.replace("duration_s = 4.0", "duration_s = 60.0"))
    pair = ProcessPair(scenario_path, small_gain_table_path, tmp_path / "run", speedup=1.0,
                       fsw_args=["--eta-cmd", "10"])
    with pair, pair.observer() as session:
        pair.start()
        deadline = time.monotonic() + 60.0   # a loaded machine starts the flight software slowly
        while time.monotonic() < deadline:
            try:
                if query_status(session, timeout_s=5.0).link_up:
                    break
            except NoAnswerError:   # not serving its status yet: still starting
                pass
            time.sleep(0.05)
        pair.fsw.send_signal(signal.SIGTERM)
        assert pair.fsw.wait(timeout=10.0) == 0, pair.stderr("fsw")
        pair.sim.send_signal(signal.SIGINT)
        assert pair.sim.wait(timeout=10.0) == 0, pair.stderr("sim")
    sim, fsw = pair.summaries()
    assert fsw["end_reason"] == "stopped by signal" and fsw["steps"] > 0
    assert sim["end_reason"] == "stopped by signal" and not sim["completed"]
    assert sim["sim_time_s"] < 60.0
