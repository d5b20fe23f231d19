"""The launcher (project issue #5, item 5; spec sitl.md, "Scenarios and the launcher"): one scenario
end to end through the real processes and links.

1. start the ground logger (`vfa-ground log`, Zenoh -> MCAP) and wait until it is writing;
2. start the flight software (`vfa-fsw run`, lockstep) and wait until it answers `vfa/fsw/status`;
3. play the scenario's commands through the ground command path (Zenoh query `vfa/fsw/cmd`), each
   with `apply_at_sim_time_us` = its scenario time, so in lockstep it takes effect at exactly that
   step (the in-process loop applies commands the same way);
4. start the simulator (`vfa-sim serve`, lockstep) and wait for both to end the run;
5. stop the logger (SIGINT: it closes the MCAP), read the log back with the standard `mcap`
   reader and compute the same summary as the in-process run from `vfa/sim/truth` (true A_z, plant
   state) and `vfa/fsw/control` (the commands the flight software flew).
Everything runs on loopback with free ports; every process's stderr and summary lands in the run
directory.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fsw.control.laws import AdaptationConfig
from proto.scenario import Scenario
from proto.topics import ADAPTATION_KEY, CONTROL_KEY, TRUTH_KEY
from proto.zenoh_session import free_loopback_port, loopback_endpoint
from simulator.envelope import divergence_reason
from sitl.assumptions import check_assumptions
from sitl.bench_processes import ProcessPair
from sitl.metrics import tracking_summary

LOGGER_READY_TIMEOUT_S = 30.0
RUN_TIMEOUT_FACTOR_S = 2.0      # generous: the run may not take longer than 2 wall s per sim s (+60 s)


class LaunchError(RuntimeError):
    """A process failed to start or the run did not finish; the message says which and why."""


class LoggerProcess:
    """`vfa-ground log` on its own Zenoh port (the other processes connect to it)."""

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        self.zenoh_port = free_loopback_port()
        self.stderr_path = out_dir / "logger.stderr"
        self.process: subprocess.Popen | None = None
        self.log_path: Path | None = None

    def start(self) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith("VFA_ZENOH_")}
        env["PYTHONUNBUFFERED"] = "1"
        argv = [sys.executable, "-m", "ground.cli", "log", "--out", str(self.out_dir),
                "--zenoh-listen", loopback_endpoint(self.zenoh_port)]
        self.process = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=self.stderr_path.open("wb"))
        deadline = time.monotonic() + LOGGER_READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise LaunchError(f"the logger exited with {self.process.returncode}: {self._stderr()}")
            for line in self._stderr().splitlines():
                if line.startswith("vfa-ground log: writing "):
                    self.log_path = Path(line.split("writing ", 1)[1].split(" (", 1)[0])
                    return
            time.sleep(0.05)
        raise LaunchError(f"the logger did not start within {LOGGER_READY_TIMEOUT_S} s: {self._stderr()}")

    def stop(self, timeout_s: float = 60.0) -> int:
        if self.process is None:
            return 0
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode

    def _stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""


def read_run_log(log_path: Path) -> dict[str, np.ndarray]:
    """The trace of a run from its MCAP log (standard reader, schemas from the file)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    truth: dict[int, tuple] = {}
    control: dict[int, tuple] = {}
    norms: dict[int, tuple] = {}
    with log_path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=[TRUTH_KEY, CONTROL_KEY, ADAPTATION_KEY]):
            if channel.topic == TRUTH_KEY:
                s = msg.state
                truth[msg.sim_time_us] = (msg.az, s.v, s.alpha, s.h, s.theta, s.q, s.eta, s.eta_dot)
            elif channel.topic == CONTROL_KEY:
                control[msg.sim_time_us] = (msg.az_cmd, msg.eta_cmd, msg.failsafe)
            else:
                norms[msg.sim_time_us] = (msg.lambda_norm, msg.psi1_norm, msg.psi2_norm, msg.psi_m_norm)
    times = sorted(t for t in truth if t in control)
    if not times:
        raise LaunchError(f"{log_path}: no simulation step has both truth and control telemetry")
    tr = np.array([truth[t] for t in times])
    ct = np.array([control[t][:2] for t in times])
    trace = {"time_s": np.array(times) / 1e6, "az": tr[:, 0], "V": tr[:, 1], "alpha": tr[:, 2], "q": tr[:, 5],
             "eta": tr[:, 6], "az_cmd": ct[:, 0], "eta_cmd": ct[:, 1],
             "failsafe": np.array([1.0 if control[t][2] else 0.0 for t in times]),
             "state": tr[:, 1:]}
    nt = sorted(norms)
    for i, key in enumerate(("lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm")):
        trace[key] = np.interp(trace["time_s"], np.array(nt) / 1e6, [norms[t][i] for t in nt]) if nt else \
            np.full(len(times), np.nan)
    return trace


def run_processes(scenario: Scenario, scenario_path: str, gains_path: str, controller: str | None,
                  actuator_tau_s: float | None, out_dir: Path | None, progress: bool = False,
                  plot: bool = False) -> dict:
    """Run ``scenario`` through logger + flight software + simulator; returns the summary."""
    wall0 = time.perf_counter()
    mode = controller or scenario.controller
    if out_dir is None:
        out_dir = Path("runs") / f"{scenario.name}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    out_dir = out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    logger = LoggerProcess(out_dir)
    sim_args = [] if actuator_tau_s is None else ["--actuator-tau", f"{actuator_tau_s!r}"]
    pair = ProcessPair(Path(scenario_path), Path(gains_path), out_dir / "processes", lockstep=True,
                       sim_args=sim_args,
                       fsw_args=["--controller", mode, "--eta-cmd", f"{scenario.eta0_deg!r}", "--az-cmd", "0"],
                       extra_zenoh_connect=[loopback_endpoint(logger.zenoh_port)])
    try:
        logger.start()
        if progress:
            print(f"vfa-sitl: logger writing {logger.log_path}", file=sys.stderr, flush=True)
        with pair:
            pair.start_with_scenario_commands()
            if progress:
                print("vfa-sitl: flight software ready, commands queued, simulator started", file=sys.stderr,
                      flush=True)
            codes = pair.wait(RUN_TIMEOUT_FACTOR_S * scenario.duration_s + 60.0)
            if codes != (0, 0):
                raise LaunchError(f"run did not finish cleanly: exit codes (sim, fsw) = {codes}\n"
                                  f"simulator: {pair.stderr('sim')[-2000:]}\nflight software: "
                                  f"{pair.stderr('fsw')[-2000:]}")
            sim_summary, fsw_summary = pair.summaries()
    finally:
        logger_code = logger.stop()
    if logger_code not in (0, -signal.SIGINT, 130):
        raise LaunchError(f"the logger exited with {logger_code}: {logger._stderr()[-2000:]}")
    wall = time.perf_counter() - wall0
    trace = read_run_log(logger.log_path)
    eta_trim = math.radians(scenario.eta0_deg)
    reason = None
    for row in trace["state"]:
        reason = divergence_reason((row[0], row[1], row[2], row[3], row[4], row[5], row[6]), eta_trim)
        if reason is not None:
            break
    if reason is None and not sim_summary.get("completed", False):
        reason = f"the run stopped early: {sim_summary.get('end_reason')}"
    metrics = tracking_summary(trace["time_s"], trace["az"], trace["az_cmd"], trace["eta"], trace["eta_cmd"],
                               scenario.evaluation_start_s)
    sim_time = float(sim_summary.get("sim_time_s", trace["time_s"][-1]))
    log_summary_path = logger.log_path.with_suffix(".summary.json")
    log_summary = json.loads(log_summary_path.read_text()) if log_summary_path.exists() else {}
    summary = {
        "mode": "processes", "scenario": scenario.name, "controller": mode,
        "actuator_tau_s": float(actuator_tau_s if actuator_tau_s is not None else scenario.actuator_tau_s[0]),
        "sim_time_s": sim_time, "wall_time_s": wall, "speed_factor": sim_time / wall,
        "diverged": reason is not None, "divergence_reason": reason, **metrics,
        "log": str(logger.log_path), "log_messages": log_summary.get("messages"),
        "log_sequence_gaps": log_summary.get("gaps"), "gain_table": str(gains_path),
        "fsw": {k: fsw_summary.get(k) for k in ("steps", "overruns", "failsafe_entries", "commands_applied",
                                                 "dropped", "step_time_us")},
        "sim": {k: sim_summary.get(k) for k in ("end_reason", "samples_sent", "resends", "duplicates",
                                                 "speed_factor")},
        "actuator_model": scenario.actuator_model, "uncertainty_scale": scenario.uncertainty_scale,
        # the fsw process runs the default adaptation configuration (fsw/control/laws.py)
        "assumptions": check_assumptions(scenario, float(actuator_tau_s if actuator_tau_s is not None
                                                         else scenario.actuator_tau_s[0]), AdaptationConfig()),
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    if plot:
        from ground.plots import plot_adaptation, plot_tracking

        label = f"{mode}, tau = {summary['actuator_tau_s']:g} s (SITL)"
        plot_tracking({label: trace}, out_dir / "tracking.png", scenario.name)
        plot_adaptation({label: trace}, out_dir / "adaptation.png", scenario.name)
        summary["plots"] = [str(out_dir / "tracking.png"), str(out_dir / "adaptation.png")]
    return summary


def run_up(scenario: Scenario, scenario_path: str, gains_path: str, controller: str | None, duration_s: float | None,
           out_dir: Path, play_commands: bool = False) -> dict:
    """`vfa-sitl up`: the same processes in real time on the default Zenoh ports (flight software
    tcp/127.0.0.1:7447, simulator 7448, logger 7449: what `vfa-ground` connects to without flags), for
    interactive use with the ground CLI. Ends after ``duration_s`` wall seconds, at the end of the
    scenario, or on Ctrl-C / SIGTERM, stopping every process cleanly and closing the log."""
    from proto.zenoh_session import default_settings

    mode = controller or scenario.controller
    out_dir = out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    ports = {role: int(default_settings(role).listen[0].rsplit(":", 1)[1]) for role in ("fsw", "sim", "logger")}
    logger = LoggerProcess(out_dir)
    logger.zenoh_port = ports["logger"]
    pair = ProcessPair(Path(scenario_path), Path(gains_path), out_dir / "processes", lockstep=False,
                       fsw_args=["--controller", mode, "--eta-cmd", f"{scenario.eta0_deg!r}", "--az-cmd", "0"],
                       extra_zenoh_connect=[loopback_endpoint(ports["logger"])], connect_timeout_s=60.0,
                       sim_zenoh_port=ports["sim"], fsw_zenoh_port=ports["fsw"])
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    ended_by = "scenario end"
    try:
        logger.start()
        with pair:
            if play_commands:
                pair.start_with_scenario_commands()
            else:
                pair.start()
            print(f"vfa-sitl up: running in real time; log {logger.log_path}; try `vfa-ground status` and "
                  f"`vfa-ground step az -1`; Ctrl-C stops", file=sys.stderr, flush=True)
            while True:
                codes = (pair.sim.poll(), pair.fsw.poll())
                if all(c is not None for c in codes) or any(c not in (None, 0) for c in codes):
                    if any(c not in (None, 0) for c in codes):
                        ended_by = f"a process failed: exit codes (sim, fsw) = {codes}"
                    break
                if stop["signal"] is not None:
                    ended_by = f"signal {signal.Signals(stop['signal']).name}"
                    break
                if duration_s is not None and time.monotonic() - t0 >= duration_s:
                    ended_by = f"duration {duration_s:g} s"
                    break
                time.sleep(0.1)
            pair.stop()
            codes = (pair.sim.returncode, pair.fsw.returncode)
    finally:
        logger.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return {"mode": "up", "ended_by": ended_by, "wall_time_s": time.monotonic() - t0, "exit_codes": list(codes),
            "log": str(logger.log_path), "out": str(out_dir)}
