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
from fsw.gcs import DEFAULT_GCS_ADDRESS, UNSIGNED_LOOPBACK_OPTION
from ground.live import DEFAULT_PORT as DEFAULT_LIVE_PORT  # the Foxglove WebSocket convention
from proto.adaptation import override_to_args
from proto.exit_codes import EXIT_INTERRUPTED, EXIT_PEER_LOST
from proto.scenario import Scenario
from proto.topics import ADAPTATION_KEY, CONTROL_KEY, TRUTH_KEY
from proto.zenoh_access import AccessRole
from simulator.envelope import divergence_reason
from sitl.analysis.assumptions import check_assumptions
from sitl.analysis.metrics import json_safe, tracking_summary, wall_times
from sitl.bench.processes import ProcessPair
from sitl.run.session import SessionError, SitlSession

LOGGER_READY_TIMEOUT_S = 30.0
LOGGER_STOP_TIMEOUT_S = 30.0    # without progress (its log not growing) after SIGINT: killed
LOGGER_STOP_LIMIT_S = 600.0     # with progress: at most this long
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
        """SIGINT, then wait: while the process shows progress (:meth:`progress`, e.g. a log still being
        written as the logger drains what it received), up to LOGGER_STOP_LIMIT_S; killed after ``timeout_s``
        without progress. (A logger behind a fast lockstep run on a loaded machine has a backlog to write
        after the run ends; killing it at a fixed 30 s lost such logs, seen in a regression suite of 11 runs.)"""
        if self.process is None:
            return 0
        if self.process.poll() is None:
            self.stopped_by_launcher = True
            self.process.send_signal(signal.SIGINT)
            started = last_change = time.monotonic()
            last = self.progress()
            while self.process.poll() is None:
                now = time.monotonic()
                current = self.progress()
                if current != last:
                    last, last_change = current, now
                if now - last_change > timeout_s or now - started > LOGGER_STOP_LIMIT_S:
                    self.process.kill()
                    break
                time.sleep(0.2)
            self.process.wait()
        return self.process.returncode

    def progress(self) -> object:
        """Something that changes while the process still works towards its exit (default: nothing)."""
        return None

    def _stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    @property
    def stderr(self) -> str:
        """What the process wrote to stderr so far (its file)."""
        return self._stderr()

    @property
    def exited(self) -> bool:
        """Whether the process ended on its own (it must run until the launcher stops it)."""
        return self.process is not None and not self.stopped_by_launcher and self.process.poll() is not None


class LoggerProcess(_GroundClientProcess):
    """`vfa-ground log` as the session's ``logger`` role (subscribe only)."""

    def __init__(self, out_dir: Path, session: SitlSession):
        self.out_dir = out_dir
        self.session = session
        self.stderr_path = out_dir / "logger.stderr"
        self.process: subprocess.Popen | None = None
        self.log_path: Path | None = None
        self.stopped_by_launcher = False

    def progress(self) -> object:
        """The log's size and its summary's presence: they change while the logger drains and closes."""
        sizes = []
        for path in (self.log_path, None if self.log_path is None else self.log_path.with_suffix(".summary.json"),
                     self.stderr_path):
            try:
                sizes.append(path.stat().st_size if path is not None else -1)
            except OSError:
                sizes.append(-1)
        return tuple(sizes)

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



UP_NORMAL_ENDS = ("signal", "duration", "scenario end")


def up_log_check(logger: LoggerProcess, logger_code: int, sim_summary: dict,
                 fsw_summary: dict) -> tuple[list[str], str | None]:
    """(what makes an ``up`` session's log incomplete, why it could not be checked or None). Incomplete:
    the logger failed, wrote no summary, or misses samples the processes say they published
    (``log_completeness``; the processes stop before the logger). Not checked: a process has no summary
    to compare with, because the session was stopped while it was still starting (a process that
    failed on its own fails the session before this)."""
    if logger.log_path is None:
        return ["the logger never started writing"], None
    if logger_code not in (0, -signal.SIGINT, EXIT_INTERRUPTED):
        return [f"the logger exited with {logger_code}"], None
    summary_path = logger.log_path.with_suffix(".summary.json")
    if not summary_path.exists():
        return [f"the logger wrote no summary beside {logger.log_path}"], None
    missing = [PROCESS_NAMES[name] for name, summary in (("sim", sim_summary), ("fsw", fsw_summary)) if not summary]
    if missing:
        return [], (f"{' and '.join(missing)} wrote no summary (stopped while starting): the log is not checked "
                    "against what was published")
    return log_completeness(json.loads(summary_path.read_text()), sim_summary, fsw_summary), None


class LivePortBusyError(LaunchError):
    """The Foxglove bridge could not listen: its port is taken."""


def start_live_view(live: LiveProcess, out_dir: Path, session: SitlSession, fallback: bool) -> LiveProcess:
    """Start the Foxglove bridge; when its port is busy, a free port instead if ``fallback`` (the
    default port: said on stderr), else an error that says what to pass (issue 25, item 9)."""
    try:
        live.start()
        return live
    except LivePortBusyError:
        if not fallback:
            raise LaunchError(f"--live-port {live.requested_port}: the Foxglove live view cannot listen on "
                              f"{live.host}:{live.requested_port}: the port is in use (another vfa-sitl up?); "
                              "pass --live-port 0 for a free port, or --no-live") from None
    replacement = LiveProcess(out_dir, session, 0, live.host)
    replacement.start()
    print(f"vfa-sitl up: warning: port {live.requested_port} is in use; the Foxglove live view listens on "
          f"{replacement.url} instead (--live-port PORT to choose)", file=sys.stderr, flush=True)
    return replacement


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
                error = LivePortBusyError if "in use" in self._stderr().lower() else LaunchError
                raise error(f"the Foxglove bridge (vfa-ground live) exited with {self.process.returncode}: "
                            f"{self._stderr()[-2000:]}")
            text = self.port_file.read_text().strip() if self.port_file.exists() else ""
            if text.isdigit():
                self.port = int(text)
                return
            time.sleep(0.05)
        raise LaunchError(f"the Foxglove bridge did not start within {LOGGER_READY_TIMEOUT_S} s: {self._stderr()}")



def _indented(text: str, label: str = "", limit: int = 2000) -> str:
    """The tail of a process's stderr as indented lines under an error line, or "" when it wrote
    nothing (issue 25, item 7: no empty sections)."""
    text = text.strip()
    if not text:
        return ""
    lines = text[-limit:].splitlines()
    if label:
        return "\n  " + label + "\n    " + "\n    ".join(lines)
    return "\n  " + "\n  ".join(lines)


def run_failure_message(codes: tuple[int | None, int | None], stderr_by_process: dict[str, str]) -> str:
    """The error of a failed ``run``: one line naming the process that failed, then the tail of each
    process's stderr under its name, only for those that wrote something (issue 25, item 7)."""
    return f"the run failed: {process_failure(codes)}" + "".join(
        _indented(stderr_by_process.get(name, ""), f"{PROCESS_NAMES[name]}:") for name in ("sim", "fsw"))


def prepare_with_progress(pair: ProcessPair, progress: bool) -> None:
    """``pair.prepare()`` (the kernels, loaded or compiled once before the processes start), saying so
    on the terminal when ``progress`` (issue 25, item 6: a cold compile takes about a minute)."""
    from proto.cache_dirs import jit_cache_dir
    from sitl.run.jit import kernels_cached, kernels_prepared

    if not progress or kernels_prepared():
        pair.prepare()
        return
    what = ("loading the compiled kernels" if kernels_cached() else
            "compiling the kernels (numba; the first run on this machine, about a minute; then cached)")
    print(f"vfa-sitl: {what} in {jit_cache_dir()} ...", file=sys.stderr, flush=True)
    started = time.perf_counter()
    pair.prepare()
    print(f"vfa-sitl: kernels ready in {time.perf_counter() - started:.1f} s", file=sys.stderr, flush=True)


class FlightProgress:
    """The flight's progress on the terminal (issue 25, item 6): the flight software's simulation time
    from ``vfa/fsw/status`` (ground role) every ``interval_s`` of wall clock, on one line rewritten in
    place. Best effort: a status query that is not answered in time is skipped, never an error."""

    def __init__(self, session: SitlSession, duration_s: float, interval_s: float = 2.0) -> None:
        from proto.zenoh_session import ZenohSessionError, open_session

        self.duration_s, self.interval_s = duration_s, interval_s
        self.started = time.monotonic()
        self.next_at = self.started + interval_s
        self.printed = False
        self.description = session.settings(AccessRole.GROUND).describe()
        try:
            self.zenoh = open_session(session.settings(AccessRole.GROUND))
        except ZenohSessionError:
            self.zenoh = None

    def update(self) -> None:
        from ground.command_client import NoAnswerError, QueryReplyError, query_status

        now = time.monotonic()
        if self.zenoh is None or now < self.next_at:
            return
        self.next_at = now + self.interval_s
        try:
            status = query_status(self.zenoh, 1.0, self.description)
        except (NoAnswerError, QueryReplyError):
            return
        sim_s = status.sim_time_us / 1e6
        wall_s = now - self.started
        print(f"\rvfa-sitl: flight {sim_s:7.1f} of {self.duration_s:g} s simulated, {wall_s:5.0f} s wall "
              f"({sim_s / max(wall_s, 1e-9):.1f}x real time)", end="", file=sys.stderr, flush=True)
        self.printed = True

    def close(self) -> None:
        if self.printed:
            print(file=sys.stderr, flush=True)
        if self.zenoh is not None:
            self.zenoh.close()
            self.zenoh = None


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
    never_sampled = not sim_summary.get("samples_sent") and not float(sim_summary.get("sim_time_s") or 0.0)
    expected = {TRUTH_KEY: (0 if never_sampled else    # stopped before its first period: it published no truth
                            round(float(sim_summary.get("sim_time_s", 0.0)) * 1e6 / period_us) + 1
                            if period_us else None),
                CONTROL_KEY: fsw_summary.get("steps")}
    channels = log_summary.get("channels", {})
    problems = []
    for key, count in expected.items():
        record = channels.get(key)
        if record is None:
            if count != 0:   # a process that never stepped published nothing: nothing is missing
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
                u_cmd = tuple(msg.u_cmd) if len(msg.u_cmd) == 2 else (math.nan, math.nan)   # [d_ao, d_ec] from trim
                control[msg.sim_time_us] = (msg.az_cmd, msg.eta_cmd, msg.failsafe, *u_cmd)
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
             "u_ao": np.array([control[t][3] for t in times]), "u_ec": np.array([control[t][4] for t in times]),
             "state": tr[:, 1:]}
    nt = sorted(norms)
    for i, key in enumerate(("lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm")):
        trace[key] = np.interp(trace["time_s"], np.array(nt) / 1e6, [norms[t][i] for t in nt]) if nt else \
            np.full(len(times), np.nan)
    return trace


LATEST_LOG_NAME = "run.mcap"


def link_latest_log(log_path: Path) -> Path | None:
    """``DIR/run.mcap``, a relative symbolic link to the newest log of ``DIR`` (issue 25, item 14: each
    rerun into the same ``--out`` adds a log, the older ones stay; ``run.mcap`` is always the latest).
    None (and nothing touched) when ``run.mcap`` exists and is not such a link."""
    link = log_path.parent / LATEST_LOG_NAME
    if link.exists() and not link.is_symlink():
        return None
    temporary = link.with_name(f".{LATEST_LOG_NAME}.{log_path.stem}")
    temporary.unlink(missing_ok=True)
    temporary.symlink_to(log_path.name)
    temporary.replace(link)   # atomic: a reader sees the old link or the new one
    return link


def run_processes(scenario: Scenario, scenario_path: str, gains_path: str, controller: str | None,
                  actuator_tau_s: float | None, out_dir: Path | None, progress: bool = False,
                  plot: bool = False, insecure: bool = False) -> dict:
    """Run ``scenario`` through logger + flight software + simulator in a session of their own
    (``sitl.run.session``); returns the summary. ``LaunchError`` names the process that failed, or what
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
            prepare_with_progress(pair, progress)
            pair.start_with_scenario_commands()
            flight_started = time.perf_counter()
            if progress:
                print("vfa-sitl: flight software ready, commands queued, simulator started", file=sys.stderr,
                      flush=True)
            flight = FlightProgress(session, scenario.duration_s) if progress else None
            deadline = time.monotonic() + RUN_TIMEOUT_FACTOR_S * scenario.duration_s + 60.0
            codes = pair.wait(0.0)
            router_failure = None
            while time.monotonic() < deadline and not logger.exited:
                codes = pair.wait(min(0.5, max(0.0, deadline - time.monotonic())))
                router_failure = session.router_failure()
                if router_failure is not None:
                    break
                if all(code is not None for code in codes) or any(code not in (None, 0) for code in codes):
                    break
                if flight is not None:
                    flight.update()
            flight_wall = time.perf_counter() - flight_started
            if flight is not None:
                flight.close()
            router_failure = router_failure or session.router_failure()
            if router_failure is not None:   # issue 25, item 2: name the router, not the log it starved
                raise LaunchError(f"{router_failure}; no summary is computed (router log: "
                                  f"{session.router_log_path})")
            if logger.exited:
                raise LaunchError(f"the logger stopped during the run (exit {logger.process.returncode}): the "
                                  f"log is incomplete, no summary is computed{_indented(logger.stderr)}")
            if codes != (0, 0):
                raise LaunchError(run_failure_message(codes, {name: pair.stderr(name) for name in ("sim", "fsw")}))
            sim_summary, fsw_summary = pair.summaries()
    finally:
        logger_code = logger.stop()
        session_summary = session.describe()
        session.stop()
        session_summary["credentials_removed"] = session.remove_credentials()
    if logger_code not in (0, -signal.SIGINT, EXIT_INTERRUPTED):
        raise LaunchError(f"the logger exited with {logger_code}: {logger._stderr()[-2000:]}")
    log_summary_path = logger.log_path.with_suffix(".summary.json")
    if not log_summary_path.exists():
        raise LaunchError(f"the logger wrote no summary beside {logger.log_path}: the log may be incomplete")
    log_summary = json.loads(log_summary_path.read_text())
    problems = log_completeness(log_summary, sim_summary, fsw_summary)
    if problems:
        raise LaunchError(f"the log {logger.log_path} is incomplete, no summary is computed: " + "; ".join(problems))
    latest_log = link_latest_log(logger.log_path)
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
    wall = time.perf_counter() - wall0
    # issue 25, item 15: every speed and time says what it covers; every path is absolute
    summary = {
        "mode": "processes", "scenario": scenario.name, "controller": mode,
        "actuator_tau_s": float(actuator_tau_s if actuator_tau_s is not None else scenario.actuator_tau_s[0]),
        "sim_time_s": sim_time, **wall_times(wall, wall - flight_wall, sim_time),
        "diverged": reason is not None, "divergence_reason": reason, **metrics,
        "log": str(logger.log_path), "log_latest": None if latest_log is None else str(latest_log),
        "log_messages": log_summary.get("messages"),
        "log_sequence_gaps": log_summary.get("gaps"), "gain_table": str(Path(gains_path).resolve()),
        "fsw": {k: fsw_summary.get(k) for k in ("rate_hz", "steps", "overruns", "failsafe_entries", "commands_applied",
                                                 "dropped", "step_time_us")},
        "sim": {**{k: sim_summary.get(k) for k in ("end_reason", "samples_sent", "resends", "duplicates",
                                                    "non_finite_controls")},
                "loop_speed_factor": sim_summary.get("speed_factor")},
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
           live_port: int | None = DEFAULT_LIVE_PORT, gcs: str | None = DEFAULT_GCS,
           live_port_fallback: bool = False, gcs_unsigned_loopback: bool = False, progress: bool = False) -> dict:
    """`vfa-sitl up`: the same processes in real time, in a session of their own (free ports, its
    namespace, per-role credentials: ``sitl.run.session``), for interactive use with the ground CLI:
    ``DIR/ground.env`` holds what ``vfa-ground --env DIR/ground.env ...`` needs (mode 0600). With
    ``live_port`` (None: none) the Foxglove bridge serves the session on ws://127.0.0.1:PORT; with
    ``gcs`` (None: none) the flight software streams to a MAVLink ground station there (``--gcs``),
    signed with the session's ground-station key, whose passphrase goes to ``DIR/gcs-signing.passphrase``
    (issue 25, item 1); ``insecure`` or ``gcs_unsigned_loopback``: unsigned, commands from loopback. Ends
    after ``duration_s`` wall seconds, at the end of the scenario, when a process (the router included)
    fails or the plant leaves the envelope, or on Ctrl-C / SIGTERM, stopping every process and closing
    the log. The result's ``ok`` is False (and ``error`` says why) when the session ended abnormally or
    its log is incomplete; ``live_port_fallback``: a busy ``live_port`` becomes a free one (the default
    port) instead of an error (an explicit ``--live-port``)."""
    mode = controller or scenario.controller
    out_dir = out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    gcs_signed = bool(gcs) and not (insecure or gcs_unsigned_loopback)   # issue 25, item 1
    session = SitlSession(out_dir, insecure=insecure, gcs_signing=gcs_signed)
    logger = LoggerProcess(out_dir, session)
    live = None if live_port is None else LiveProcess(out_dir, session, live_port)
    gcs_args = () if not gcs else ("--gcs", gcs) if gcs_signed else ("--gcs", gcs, UNSIGNED_LOOPBACK_OPTION)
    pair = ProcessPair(Path(scenario_path), Path(gains_path), out_dir / "processes", lockstep=False,
                       fsw_args=["--controller", mode, "--eta-cmd", f"{scenario.eta0_deg!r}", "--az-cmd", "0",
                                 *override_to_args(scenario.adaptation), *gcs_args],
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
        session.write_gcs_signing(out_dir)   # issue 25, item 1: beside ground.env (or stale files removed)
        logger.start()
        if live is not None:
            live = start_live_view(live, out_dir, session, live_port_fallback)
        with pair:
            prepare_with_progress(pair, progress)
            if play_commands:
                pair.start_with_scenario_commands()
            else:
                pair.start()
            ground_flags = f"--env {ground_env}" + (" --insecure" if insecure else "")   # issue 25, item 10
            print(f"vfa-sitl up: session {session.session_id} running in real time; log {logger.log_path}; "
                  f"ground credentials {ground_env}: try `vfa-ground status {ground_flags}` and "
                  f"`vfa-ground step az -1 {ground_flags}`; Ctrl-C stops", file=sys.stderr, flush=True)
            if live is not None:
                print(f"vfa-sitl up: Foxglove: open connection -> Foxglove WebSocket -> {live.url}, layout "
                      f"ground/foxglove/vfa-layout.json", file=sys.stderr, flush=True)
            for line in session.gcs_instructions(gcs) if gcs else ():   # issue 25, item 1
                print(f"vfa-sitl up: {line}", file=sys.stderr, flush=True)
            while True:
                codes = (pair.sim.poll(), pair.fsw.poll())
                if all(c is not None for c in codes) or any(c not in (None, 0) for c in codes):
                    if any(c not in (None, 0) for c in codes):
                        ended_by = f"a process failed: {process_failure(codes)}"
                    break
                if logger.exited:
                    ended_by = f"the logger stopped during the run (exit {logger.process.returncode})"
                    break
                router_failure = session.router_failure()   # issue 25, item 2
                if router_failure is not None:
                    ended_by = router_failure
                    break
                if live is not None and live.exited:
                    ended_by = f"the Foxglove bridge stopped during the run (exit {live.process.returncode})"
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
        logger_code = logger.stop()
        session_summary = session.describe()
        session.stop()
        # issue 25, item 18: the session's secrets go with it (its router is gone: they open nothing)
        session_summary["credentials_removed"] = session.remove_credentials()
        if ground_env.exists():
            ground_env.unlink()
            session_summary["credentials_removed"].append(ground_env.name)
        session_summary["credentials_removed"] += session.remove_gcs_signing()   # issue 25, items 1 and 18
        for s, handler in previous.items():
            signal.signal(s, handler)
    sim_summary = json.loads(pair.sim_summary_path.read_text()) if pair.sim_summary_path.exists() else {}
    fsw_summary = json.loads(pair.fsw_summary_path.read_text()) if pair.fsw_summary_path.exists() else {}
    if ended_by == "scenario end" and sim_summary and not sim_summary.get("completed", False):   # left the envelope
        ended_by = f"the simulator ended the run: {sim_summary.get('end_reason')}"
    # issue 25, item 2: a log that stops early is never a success
    log_problems, log_unchecked = up_log_check(logger, logger_code, sim_summary, fsw_summary)
    ok = ended_by.startswith(UP_NORMAL_ENDS) and not log_problems
    error = None if ok else (f"{ended_by}" if not ended_by.startswith(UP_NORMAL_ENDS)
                             else f"the log {logger.log_path} is incomplete: " + "; ".join(log_problems))
    latest_log = link_latest_log(logger.log_path) if logger.log_path is not None and logger.log_path.exists() \
        else None
    return json_safe({"mode": "up", "ok": ok, "error": error, "ended_by": ended_by,
                      "wall_time_s": time.monotonic() - t0, "log_problems": log_problems,
                      "log_checked": log_unchecked is None, "log_unchecked_reason": log_unchecked,
                      "exit_codes": list(codes), "log": str(logger.log_path),
                      "log_latest": None if latest_log is None else str(latest_log), "out": str(out_dir),
                      "ground_env": str(ground_env), "session": session_summary,
                      "live": None if live is None else live.url, "gcs": gcs,
                      "gcs_commands": None if not gcs else "signed" if gcs_signed else "unsigned_loopback",
                      **session.describe_gcs()})
