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
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fsw.control.laws import AdaptationConfig
from fsw.gcs import DEFAULT_GCS_ADDRESS
from ground.live import DEFAULT_PORT as DEFAULT_LIVE_PORT  # the Foxglove WebSocket convention
from proto.adaptation import override_to_args
from proto.exit_codes import EXIT_PEER_LOST
from proto.scenario import Scenario
from proto.topics import ADAPTATION_KEY, CONTROL_KEY, TRUTH_KEY
from proto.zenoh_access import AccessRole
from simulator.envelope import divergence_reason
from sitl.assumptions import check_assumptions
from sitl.bench_processes import ProcessPair
from sitl.metrics import json_safe, tracking_summary
from sitl.session import SessionError, SitlSession

LOGGER_READY_TIMEOUT_S = 30.0
LOGGER_STOP_TIMEOUT_S = 30.0
RUN_TIMEOUT_FACTOR_S = 2.0      # generous: the run may not take longer than 2 wall s per sim s (+60 s)
DEFAULT_GCS = DEFAULT_GCS_ADDRESS  # fsw.gcs: the PX4/ArduPilot SITL convention, where QGroundControl listens
PROCESS_NAMES = {"sim": "the simulator", "fsw": "the flight software"}


class LaunchError(RuntimeError):
    """A process failed to start or the run did not finish; the message says which and why."""


class _GroundClientProcess:
    """A ground client the launcher starts and stops (SIGINT, then kill after ``timeout_s``)."""

    process: subprocess.Popen | None
    stderr_path: Path
    stopped_by_launcher: bool

    def _spawn(self, session: SitlSession, arguments: list[str]) -> None:
        """``vfa-ground ARGUMENTS`` as the session's ``logger`` role (``--insecure`` if the session is)."""
        argv = [sys.executable, "-m", "ground.cli", *arguments, *(["--insecure"] if session.insecure else [])]
        self.process = subprocess.Popen(argv, env=session.environment(AccessRole.LOGGER),
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=self.stderr_path.open("wb"))

    def stop(self, timeout_s: float = LOGGER_STOP_TIMEOUT_S) -> int:
        if self.process is None:
            return 0
        if self.process.poll() is None:
            self.stopped_by_launcher = True
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode

    def _stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    @property
    def stderr(self) -> str:
        """What the process wrote to stderr so far (its file)."""
        return self._stderr()


class LoggerProcess(_GroundClientProcess):
    """`vfa-ground log` as the session's ``logger`` role (subscribe only)."""

    def __init__(self, out_dir: Path, session: SitlSession):
        self.out_dir = out_dir
        self.session = session
        self.stderr_path = out_dir / "logger.stderr"
        self.process: subprocess.Popen | None = None
        self.log_path: Path | None = None
        self.stopped_by_launcher = False

    def start(self) -> None:
        self._spawn(self.session, ["log", "--out", str(self.out_dir)])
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

    @property
    def exited(self) -> bool:
        """Whether the logger ended on its own (it must run until the launcher stops it)."""
        return self.process is not None and not self.stopped_by_launcher and self.process.poll() is not None



class LiveProcess(_GroundClientProcess):
    """`vfa-ground live` (the Foxglove WebSocket bridge, ``ground.live``) as the session's ``logger``
    role: it reads what the logger reads, nothing more. ``port`` 0 lets the OS choose; the port it
    got is read from its ``--port-file``."""

    def __init__(self, out_dir: Path, session: SitlSession, port: int = DEFAULT_LIVE_PORT,
                 host: str = "127.0.0.1") -> None:
        self.session, self.host, self.requested_port = session, host, port
        self.stderr_path = out_dir / "live.stderr"
        self.port_file = out_dir / "live.port"
        self.process: subprocess.Popen | None = None
        self.port: int | None = None
        self.stopped_by_launcher = False

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self) -> None:
        self.port_file.unlink(missing_ok=True)
        self._spawn(self.session, ["live", "--host", self.host, "--port", str(self.requested_port),
                                   "--port-file", str(self.port_file)])
        deadline = time.monotonic() + LOGGER_READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise LaunchError(f"the Foxglove bridge (vfa-ground live) exited with {self.process.returncode}: "
                                  f"{self._stderr()[-2000:]}")
            text = self.port_file.read_text().strip() if self.port_file.exists() else ""
            if text.isdigit():
                self.port = int(text)
                return
            time.sleep(0.05)
        raise LaunchError(f"the Foxglove bridge did not start within {LOGGER_READY_TIMEOUT_S} s: {self._stderr()}")



def describe_exit(name: str, code: int | None) -> str:
    """``the flight software was killed by SIGKILL``, ``the simulator lost its peer (exit 4)``..."""
    who = PROCESS_NAMES.get(name, name)
    if code is None:
        return f"{who} was still running (stopped by the launcher)"
    if code < 0:
        return f"{who} died: killed by {signal.Signals(-code).name}"
    if code == EXIT_PEER_LOST:
        return f"{who} lost its peer (exit {code})"
    return f"{who} exited with {code}"


def process_failure(codes: tuple[int | None, int | None]) -> str:
    """Which process failed first and how the other ended (launcher error message)."""
    named = dict(zip(("sim", "fsw"), codes, strict=True))
    failed = [name for name, code in named.items() if code not in (None, 0, EXIT_PEER_LOST)]
    order = failed + [name for name in named if name not in failed]
    return "; ".join(describe_exit(name, named[name]) for name in order)


def log_completeness(log_summary: dict, sim_summary: dict, fsw_summary: dict) -> list[str]:
    """What is missing from the log: per key, the sequence coverage against the number of samples the
    publishing process says it produced (truth: one per simulated period; control: one per step)."""
    period_us = int(sim_summary.get("control_period_us") or 0)
    expected = {TRUTH_KEY: (round(float(sim_summary.get("sim_time_s", 0.0)) * 1e6 / period_us) + 1
                            if period_us else None),
                CONTROL_KEY: fsw_summary.get("steps")}
    channels = log_summary.get("channels", {})
    problems = []
    for key, count in expected.items():
        record = channels.get(key)
        if record is None:
            problems.append(f"{key}: no message in the log")
            continue
        if record.get("first_seq") != 0:
            problems.append(f"{key}: the log starts at seq {record.get('first_seq')}, not 0")
        if record.get("missing"):
            problems.append(f"{key}: {record['missing']} messages missing in {len(record.get('gaps', []))} gaps")
        if record.get("publisher_restarts"):
            problems.append(f"{key}: {record['publisher_restarts']} publisher restarts (another publisher?)")
        if count is not None and record.get("messages") != count:
            problems.append(f"{key}: {record.get('messages')} messages logged, {count} published")
    return problems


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
                  plot: bool = False, insecure: bool = False) -> dict:
    """Run ``scenario`` through logger + flight software + simulator in a session of their own
    (``sitl.session``); returns the summary. ``LaunchError`` names the process that failed, or what
    the log is missing."""
    wall0 = time.perf_counter()
    mode = controller or scenario.controller
    if out_dir is None:
        out_dir = Path("runs") / f"{scenario.name}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    out_dir = out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    session = SitlSession(out_dir, insecure=insecure)
    logger = LoggerProcess(out_dir, session)
    sim_args = [] if actuator_tau_s is None else ["--actuator-tau", f"{actuator_tau_s!r}"]
    pair = ProcessPair(Path(scenario_path), Path(gains_path), out_dir / "processes", lockstep=True,
                       sim_args=sim_args, insecure=insecure, session=session,
                       fsw_args=["--controller", mode, "--eta-cmd", f"{scenario.eta0_deg!r}", "--az-cmd", "0",
                                 *override_to_args(scenario.adaptation)])
    try:
        try:
            session.start()
        except SessionError as error:
            raise LaunchError(str(error)) from None
        logger.start()
        if progress:
            print(f"vfa-sitl: session {session.session_id}; logger writing {logger.log_path}", file=sys.stderr,
                  flush=True)
        with pair:
            pair.start_with_scenario_commands()
            if progress:
                print("vfa-sitl: flight software ready, commands queued, simulator started", file=sys.stderr,
                      flush=True)
            deadline = time.monotonic() + RUN_TIMEOUT_FACTOR_S * scenario.duration_s + 60.0
            codes = pair.wait(0.0)
            while time.monotonic() < deadline and not logger.exited:
                codes = pair.wait(min(0.5, max(0.0, deadline - time.monotonic())))
                if all(code is not None for code in codes) or any(code not in (None, 0) for code in codes):
                    break
            if logger.exited:
                raise LaunchError(f"the logger stopped during the run (exit {logger.process.returncode}): the "
                                  f"log is incomplete, no summary is computed\n{logger._stderr()[-2000:]}")
            if codes != (0, 0):
                raise LaunchError(f"the run failed: {process_failure(codes)}\n"
                                  f"simulator: {pair.stderr('sim')[-2000:]}\nflight software: "
                                  f"{pair.stderr('fsw')[-2000:]}")
            sim_summary, fsw_summary = pair.summaries()
    finally:
        logger_code = logger.stop()
        session_summary = session.describe()
        session.stop()
    if logger_code not in (0, -signal.SIGINT, 130):
        raise LaunchError(f"the logger exited with {logger_code}: {logger._stderr()[-2000:]}")
    log_summary_path = logger.log_path.with_suffix(".summary.json")
    if not log_summary_path.exists():
        raise LaunchError(f"the logger wrote no summary beside {logger.log_path}: the log may be incomplete")
    log_summary = json.loads(log_summary_path.read_text())
    problems = log_completeness(log_summary, sim_summary, fsw_summary)
    if problems:
        raise LaunchError(f"the log {logger.log_path} is incomplete, no summary is computed: " + "; ".join(problems))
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
                                                 "speed_factor", "non_finite_controls")},
        "session": session_summary,
        "signing": bool(sim_summary.get("signing")) and bool(fsw_summary.get("signing")),
        "link_counters": {"sim": sim_summary.get("link_counters"), "fsw": fsw_summary.get("link_counters")},
        "actuator_model": scenario.actuator_model, "uncertainty_scale": scenario.uncertainty_scale,
        # the adaptation parameters the fsw process flew (its summary: the gain table's + [adaptation])
        "adaptation": fsw_summary.get("adaptation"),
        "adaptation_override": dict(scenario.adaptation),
        "assumptions": check_assumptions(scenario, float(actuator_tau_s if actuator_tau_s is not None
                                                         else scenario.actuator_tau_s[0]),
                                         AdaptationConfig.from_dict(fsw_summary["adaptation"], "fsw.adaptation")),
    }
    summary = json_safe(summary)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str, allow_nan=False))
    if plot:
        from ground.plots import plot_adaptation, plot_tracking

        label = f"{mode}, tau = {summary['actuator_tau_s']:g} s (SITL)"
        plot_tracking({label: trace}, out_dir / "tracking.png", scenario.name)
        plot_adaptation({label: trace}, out_dir / "adaptation.png", scenario.name)
        summary["plots"] = [str(out_dir / "tracking.png"), str(out_dir / "adaptation.png")]
    return summary


def run_up(scenario: Scenario, scenario_path: str, gains_path: str, controller: str | None, duration_s: float | None,
           out_dir: Path, play_commands: bool = False, insecure: bool = False,
           live_port: int | None = DEFAULT_LIVE_PORT, gcs: str | None = DEFAULT_GCS) -> dict:
    """`vfa-sitl up`: the same processes in real time, in a session of their own (free ports, its
    namespace, per-role credentials: ``sitl.session``), for interactive use with the ground CLI:
    ``DIR/ground.env`` holds what ``vfa-ground --env DIR/ground.env ...`` needs (mode 0600). With
    ``live_port`` (None: none) the Foxglove bridge serves the session on ws://127.0.0.1:PORT; with
    ``gcs`` (None: none) the flight software streams to a MAVLink ground station there (``--gcs``). Ends
    after ``duration_s`` wall seconds, at the end of the scenario, when a process fails or the plant
    leaves the envelope, or on Ctrl-C / SIGTERM, stopping every process and closing the log."""
    mode = controller or scenario.controller
    out_dir = out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    session = SitlSession(out_dir, insecure=insecure)
    logger = LoggerProcess(out_dir, session)
    live = None if live_port is None else LiveProcess(out_dir, session, live_port)
    pair = ProcessPair(Path(scenario_path), Path(gains_path), out_dir / "processes", lockstep=False,
                       fsw_args=["--controller", mode, "--eta-cmd", f"{scenario.eta0_deg!r}", "--az-cmd", "0",
                                 *override_to_args(scenario.adaptation), *(("--gcs", gcs) if gcs else ())],
                       connect_timeout_s=60.0, insecure=insecure, session=session)
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    ended_by = "scenario end"
    codes: tuple[int | None, int | None] = (None, None)
    ground_env = out_dir / "ground.env"
    try:
        try:
            session.start()
        except SessionError as error:
            raise LaunchError(str(error)) from None
        session.write_ground_env(ground_env)
        logger.start()
        if live is not None:
            live.start()
        with pair:
            if play_commands:
                pair.start_with_scenario_commands()
            else:
                pair.start()
            print(f"vfa-sitl up: session {session.session_id} running in real time; log {logger.log_path}; "
                  f"ground credentials {ground_env}: try `vfa-ground status --env {ground_env}` and "
                  f"`vfa-ground step az -1 --env {ground_env}`; Ctrl-C stops", file=sys.stderr, flush=True)
            if live is not None:
                print(f"vfa-sitl up: Foxglove: open connection -> Foxglove WebSocket -> {live.url}, layout "
                      f"ground/foxglove/vfa-layout.json", file=sys.stderr, flush=True)
            if gcs:
                print(f"vfa-sitl up: MAVLink ground station: the flight software streams to {gcs} "
                      f"(QGroundControl, or `mavproxy.py --master=udpin:{gcs.split(':', 1)[1]}`)",
                      file=sys.stderr, flush=True)
            while True:
                codes = (pair.sim.poll(), pair.fsw.poll())
                if all(c is not None for c in codes) or any(c not in (None, 0) for c in codes):
                    if any(c not in (None, 0) for c in codes):
                        ended_by = f"a process failed: {process_failure(codes)}"
                    break
                if logger.exited:
                    ended_by = f"the logger stopped during the run (exit {logger.process.returncode})"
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
        if live is not None:
            live.stop()
        logger.stop()
        session_summary = session.describe()
        session.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    if ended_by == "scenario end" and pair.sim_summary_path.exists():
        sim_summary = json.loads(pair.sim_summary_path.read_text())
        if not sim_summary.get("completed", False):   # e.g. the plant left the envelope
            ended_by = f"the simulator ended the run: {sim_summary.get('end_reason')}"
    return json_safe({"mode": "up", "ended_by": ended_by, "wall_time_s": time.monotonic() - t0,
                      "exit_codes": list(codes), "log": str(logger.log_path), "out": str(out_dir),
                      "ground_env": str(ground_env), "session": session_summary,
                      "live": None if live is None else live.url, "gcs": gcs})
