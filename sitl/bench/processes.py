"""Speed benchmark of the two SITL processes (project issue #5, item 8; issue 11, items 2 and 4;
docs/sitl-processes.md).

Runs a scenario (default the seed study, ``scenarios/seed-fig1.toml``, 450 s) through ``vfa-sim
serve`` and ``vfa-fsw run`` as separate OS processes over loopback UDP in lockstep and reports the
speed factor (simulation time / wall time; issue 11 asks >= ``TARGET_SPEED_FACTOR``), the controller
step (sample in -> surfaces computed) and the plant step (``Plant.advance`` of one period) p50/p99
in us, where each process's wall time per period goes (``per_period_us``), the peak RSS of the
flight software, the simulator and the Zenoh router, and, from a short real-time run, the
scheduler's wake-up jitter::

    python -m sitl.bench.processes [--scenario FILE] [--gains FILE] [--realtime-seconds 10] [--json]

Without ``--json`` it prints a table.

``ProcessPair`` starts the two processes with free loopback ports and their own session (Zenoh
router, credentials, namespace, signing key: ``sitl.run.session``); the tests of the processes
(``tests/test_sitl_*.py``) use it too.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from proto.exit_codes import EXIT_FAILED, EXIT_OK
from proto.zenoh_access import AccessRole
from proto.zenoh_session import free_loopback_port
from sitl.run.session import SitlSession

REPO = Path(__file__).resolve().parents[2]
# The benchmark flies the full 450 s of the paper's Fig. 1 scenario (rd2 stays in the envelope and tracks).
SEED_SCENARIO = REPO / "scenarios" / "seed-fig1.toml"
TARGET_SPEED_FACTOR = 100.0   # issue 11, item 2 (issue 5 asked for 20)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@dataclass
class ProcessPair:
    """``vfa-sim serve`` and ``vfa-fsw run`` on loopback with free ports, each writing its summary.

    Zenoh: both are clients of a session router (``sitl.run.session.SitlSession``: its own port,
    namespace, per-role passwords and ACL), the pair's own unless ``session`` is given; an observer
    (a test, the launcher) opens ``pair.session.settings(role)``. MAVLink: signed with the session's
    key (or ``signing_key_hex``); ``insecure`` runs unsigned and unauthenticated (``--insecure``).

    Start with ``start_fsw()`` then ``start_sim()`` (or ``start()``); ``wait()`` returns both exit
    codes; ``stop()`` ends whatever still runs (SIGTERM, then kill) and the pair's own router. Use as
    a context manager.
    """

    scenario: Path
    gains: Path
    workdir: Path
    lockstep: bool = True
    speedup: float | None = None
    transport: str = "udp"
    signing_key_hex: str | None = None       # None: the session's key
    insecure: bool = False
    peer_timeout_s: float | None = None      # None: the processes' default --peer-timeout
    sim_args: Sequence[str] = ()
    fsw_args: Sequence[str] = ()
    #: pass ``--scenario`` to vfa-fsw (its control rate from the scenario); False only to test the
    #: simulator's own refusal of a flight software started at another rate
    fsw_rate_from_scenario: bool = True
    connect_timeout_s: float | None = 30.0   # each process gives up (exit 1) if the other is not heard
    session: SitlSession | None = None
    link_port: int = field(default_factory=free_udp_port)
    fsw_bind_port: int = field(default_factory=free_udp_port)
    sim: subprocess.Popen | None = None
    fsw: subprocess.Popen | None = None
    router_peak_rss_mb: float | None = None   # VmHWM of the pair's router, read by ``run_pair`` before it stops

    def __post_init__(self) -> None:
        self.scenario, self.gains = Path(self.scenario).resolve(), Path(self.gains).resolve()
        self.workdir = Path(self.workdir).resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        if self.transport == "tcp":
            self.link_port = free_loopback_port()
        self._owns_session = self.session is None
        self._prepared = False
        if self.session is None:
            self.session = SitlSession(self.workdir, insecure=self.insecure, signing_key_hex=self.signing_key_hex)

    @property
    def link(self) -> str:
        """The simulator's MAVLink address."""
        return f"{self.transport}:127.0.0.1:{self.link_port}"

    @property
    def sim_summary_path(self) -> Path:
        return self.workdir / "sim-summary.json"

    @property
    def fsw_summary_path(self) -> Path:
        return self.workdir / "fsw-summary.json"

    def _environment(self, role: AccessRole) -> dict[str, str]:
        environment = self.session.environment(role)
        if self.insecure:
            environment.pop("VFA_MAVLINK_KEY", None)
        elif self.signing_key_hex:
            environment["VFA_MAVLINK_KEY"] = self.signing_key_hex
        return environment

    def _common_flags(self) -> list[str]:
        flags = ["--insecure"] if self.insecure else []
        if self.peer_timeout_s is not None:
            flags += ["--peer-timeout", f"{self.peer_timeout_s:g}"]
        return flags

    def _spawn(self, argv: list[str], name: str, role: AccessRole) -> subprocess.Popen:
        self.prepare()
        self.start_session()
        argv = [*argv, *self._common_flags()]
        return subprocess.Popen(argv, cwd=self.workdir, env=self._environment(role), stdin=subprocess.DEVNULL,
                                stdout=(self.workdir / f"{name}.stdout").open("wb"),
                                stderr=(self.workdir / f"{name}.stderr").open("wb"))

    def start_fsw(self) -> subprocess.Popen:
        """Start ``vfa-fsw run`` (it waits for the simulator)."""
        # --scenario: the flight software takes its control rate from the scenario the simulator flies
        # (issue 26, item 1: a 200 Hz scenario failed through the processes, the rate was never passed)
        argv = [sys.executable, "-m", "fsw.cli", "run", "--gains", str(self.gains), "--link", self.link,
                "--summary-json", str(self.fsw_summary_path)]
        if self.fsw_rate_from_scenario:
            argv += ["--scenario", str(self.scenario)]
        if self.transport == "udp":
            argv += ["--bind", f"127.0.0.1:{self.fsw_bind_port}"]
        if self.connect_timeout_s is not None:
            argv += ["--connect-timeout", f"{self.connect_timeout_s:g}"]
        argv += ["--lockstep" if self.lockstep else "--realtime", *self.fsw_args]
        self.fsw = self._spawn(argv, "fsw", AccessRole.FSW)
        return self.fsw

    def start_sim(self) -> subprocess.Popen:
        """Start ``vfa-sim serve``."""
        argv = [sys.executable, "-m", "simulator.cli", "serve", "--scenario", str(self.scenario), "--link", self.link,
                "--summary-json", str(self.sim_summary_path), "--lockstep" if self.lockstep else "--realtime"]
        if self.speedup is not None:
            argv += ["--speedup", f"{self.speedup:g}"]
        if self.connect_timeout_s is not None:
            argv += ["--connect-timeout", f"{self.connect_timeout_s:g}"]
        argv += list(self.sim_args)
        self.sim = self._spawn(argv, "sim", AccessRole.SIM)
        return self.sim

    def start(self) -> None:
        """Start both (flight software first)."""
        self.start_fsw()
        self.start_sim()

    def start_with_scenario_commands(self, timeout_s: float = 20.0) -> int:
        """Start the flight software, queue every command of the scenario through the ground-command
        path (Zenoh ``vfa/fsw/cmd``, ``apply_at_sim_time_us`` = the command's time), then start the
        simulator: in lockstep each command then takes effect exactly at its step. Returns how many."""
        from ground.play import play_scenario_commands
        from proto.scenario import load_scenario
        from proto.zenoh_session import open_session

        scenario = load_scenario(self.scenario)
        self.start_fsw()
        with open_session(self.session.settings(AccessRole.GROUND)) as session:
            commands = play_scenario_commands(session, scenario, timeout_s, origin="sitl.bench.processes")
        self.start_sim()
        return len(commands)

    def wait(self, timeout_s: float, stop_on_failure: bool = True) -> tuple[int | None, int | None]:
        """Wait up to ``timeout_s`` for both to exit (or, with ``stop_on_failure``, for one to fail);
        the (sim, fsw) exit codes, None for a process still running."""
        deadline = time.monotonic() + timeout_s
        processes = [process for process in (self.sim, self.fsw) if process is not None]
        while time.monotonic() < deadline:
            codes = [process.poll() for process in processes]
            if all(code is not None for code in codes) or (
                    stop_on_failure and any(code not in (None, 0) for code in codes)):
                break
            time.sleep(0.02)
        return (None if self.sim is None else self.sim.poll(), None if self.fsw is None else self.fsw.poll())

    def stop(self, grace_s: float = 5.0) -> None:
        """SIGTERM whatever still runs, then SIGKILL after ``grace_s``; then the pair's own router."""
        for process in (self.sim, self.fsw):
            if process is not None and process.poll() is None:
                process.terminate()
        for process in (self.sim, self.fsw):
            if process is not None and process.poll() is None:
                try:
                    process.wait(timeout=grace_s)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait(timeout=grace_s)
        if self._owns_session:
            self.session.stop()

    def read_router_peak_rss(self) -> float | None:
        """The peak RSS (MB, VmHWM) of the session's router while it runs (None: no router, not Linux)."""
        router = self.session.router if self.session is not None else None
        if router is not None and router.poll() is None:
            self.router_peak_rss_mb = peak_rss_mb_of(router.pid)
        return self.router_peak_rss_mb

    def stderr(self, name: str) -> str:
        """What ``sim`` or ``fsw`` wrote on stderr."""
        path = self.workdir / f"{name}.stderr"
        return path.read_text(errors="replace") if path.exists() else ""

    def summaries(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(simulator summary, flight-software summary)."""
        return (json.loads(self.sim_summary_path.read_text()), json.loads(self.fsw_summary_path.read_text()))

    def prepare(self) -> None:
        """Before the first process: the dialect's bytecode and the compiled kernels, loaded or compiled
        here once (``sitl.run.jit``), so that the processes only load them."""
        if self._prepared:
            return
        self._prepared = True
        from fsw.gain_table import load_gain_table
        from proto.scenario import load_scenario
        from sitl.run.jit import kernels_prepared, precompile_dialect, prepare_kernels

        precompile_dialect()
        if kernels_prepared():
            return
        try:
            scenario, points = load_scenario(self.scenario), list(load_gain_table(self.gains).points)
        except (OSError, ValueError):
            return   # a bad scenario or table: the processes refuse it themselves, with their own message
        prepare_kernels(scenario, points)

    def start_session(self) -> None:
        """Start the pair's own router (if it has one and it is not running yet)."""
        if self._owns_session and self.session.router is None:
            self.session.start()

    def observer(self, role: AccessRole = AccessRole.GROUND) -> Any:
        """An open Zenoh session of ``role`` in the pair's session (close it, or use ``with``)."""
        from proto.zenoh_session import open_session

        self.start_session()
        return open_session(self.session.settings(role))

    def __enter__(self) -> ProcessPair:
        self.start_session()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()


def peak_rss_mb_of(pid: int) -> float | None:
    """Peak resident set size (MB) of a running process: ``VmHWM`` of ``/proc/PID/status`` (None if unreadable)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0   # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _per_period_us(sim: dict[str, Any], fsw: dict[str, Any]) -> dict[str, Any]:
    """Where each process's wall time per control period goes (us): the simulator's means of its
    lockstep breakdown; the flight software's medians of controller step, answer (pack, sign, send)
    and the rest of the control group (telemetry)."""
    periods = max(1, int(fsw.get("steps") or 0))
    breakdown = sim.get("wall_breakdown_s") or {}
    compute, step = (fsw[key]["p50"] for key in ("compute_time_us", "step_time_us"))
    cycle = fsw["rate_groups"]["control"]["exec_us"]["p50"]
    return {
        "period_us": 1e6 * sim["wall_time_s"] / periods,
        "sim": {name: 1e6 * seconds / periods for name, seconds in breakdown.items()},
        "fsw": {"controller": compute, "answer": step - compute, "telemetry": cycle - step},
    }


def gain_table_file(path: str | None, workdir: Path) -> Path:
    if path:
        return Path(path)
    import shutil

    from fsw.gain_cache import cached_gain_table

    target = workdir / "gain-table.json"
    shutil.copyfile(cached_gain_table()[0], target)   # the default table, built only on a cache miss
    return target


def short_scenario(scenario: Path, duration_s: float, workdir: Path, rate_hz: float | None = None) -> Path:
    """A copy of ``scenario`` cut to ``duration_s`` (commands and faults after the end dropped), at
    ``rate_hz`` if given (the internal step then at most one period)."""
    table = tomllib.loads(scenario.read_text())
    table["scenario"]["duration_s"] = duration_s
    table["scenario"]["evaluation_start_s"] = 0.0
    if rate_hz is not None:
        simulation = table.setdefault("simulation", {})
        simulation["control_rate_hz"] = rate_hz
        simulation["internal_step_s"] = min(float(simulation.get("internal_step_s", 1.0 / rate_hz)), 1.0 / rate_hz)
    table["commands"] = [c for c in table.get("commands", []) if c["time_s"] <= duration_s]
    table["faults"] = [f for f in table.get("faults", []) if f["time_s"] <= duration_s]
    lines = []
    for section, values in table.items():
        if isinstance(values, dict):
            lines.append(f"[{section}]")
            lines += [f"{key} = {json.dumps(value)}" for key, value in values.items()]
    for array in ("commands", "faults"):
        for entry in table.get(array, []):
            lines.append(f"[[{array}]]")
            lines += [f"{key} = {json.dumps(value)}" for key, value in entry.items()]
    suffix = "" if rate_hz is None else f"-{rate_hz:g}hz"
    path = workdir / f"{scenario.stem}-{duration_s:g}s{suffix}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_pair(pair: ProcessPair, timeout_s: float, with_commands: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """Start (queueing the scenario's commands first, unless told not to), wait, stop; the two
    summaries (RuntimeError with the stderr of both if a run failed)."""
    with pair:
        if with_commands:
            pair.start_with_scenario_commands()
        else:
            pair.start()
        sim_code, fsw_code = pair.wait(timeout_s)
        pair.read_router_peak_rss()
    if sim_code != 0 or fsw_code != 0:
        raise RuntimeError(f"vfa-sim exit {sim_code}, vfa-fsw exit {fsw_code}\n--- vfa-sim stderr:\n"
                           f"{pair.stderr('sim')}\n--- vfa-fsw stderr:\n{pair.stderr('fsw')}")
    return pair.summaries()


def benchmark(scenario: Path, gains: Path, workdir: Path, realtime_seconds: float, timeout_s: float) -> dict[str, Any]:
    """Lockstep run of ``scenario`` and a short real-time run; the measured numbers."""
    from sitl.bench.inprocess import machine_reference

    lockstep_dir = workdir / "lockstep"
    pair = ProcessPair(scenario, gains, lockstep_dir, lockstep=True)
    machine_before = machine_reference()
    sim, fsw = run_pair(pair, timeout_s)
    machine_after = machine_reference()
    result: dict[str, Any] = {
        "scenario": str(scenario),
        "speed_factor": sim["speed_factor"],
        "target_speed_factor": TARGET_SPEED_FACTOR,
        "controller_step_us": fsw["compute_time_us"],
        "plant_step_us": sim.get("plant_step_us"),
        "peak_rss_mb": {"fsw": fsw.get("peak_rss_mb"), "sim": sim.get("peak_rss_mb"),
                        "router": pair.router_peak_rss_mb},
        "per_period_us": _per_period_us(sim, fsw),
        # this machine's speed around the lockstep run (ns per iteration, sitl.bench.inprocess.machine_reference):
        # the speed factor moves with it from day to day and host to host
        "machine": {key: 0.5 * (machine_before[key] + machine_after[key]) for key in machine_before},
        # no logger subscribes here: telemetry is published, but Zenoh delivers it to no one (vfa-sitl run logs it)
        "logger_subscribed": False,
        "lockstep": {
            "sim_time_s": sim["sim_time_s"], "wall_time_s": sim["wall_time_s"], "speed_factor": sim["speed_factor"],
            "target_speed_factor": TARGET_SPEED_FACTOR,
            "steps": fsw["steps"], "resends": sim["resends"], "duplicates": sim["duplicates"],
            "control_compute_us": fsw["compute_time_us"],
            "control_step_us": fsw["step_time_us"],
            "control_cycle_us": fsw["rate_groups"]["control"]["exec_us"],
        },
    }
    if realtime_seconds > 0:
        short = short_scenario(scenario, realtime_seconds, workdir)
        sim_rt, fsw_rt = run_pair(ProcessPair(short, gains, workdir / "realtime", lockstep=False),
                                  realtime_seconds + 60.0)
        result["realtime"] = {
            "sim_time_s": sim_rt["sim_time_s"], "wall_time_s": sim_rt["wall_time_s"],
            "wake_up_jitter_us": fsw_rt["jitter_us"], "overruns": fsw_rt["overruns"],
            "skipped_ticks": fsw_rt["skipped_ticks"], "control_compute_us": fsw_rt["compute_time_us"],
            "control_step_us": fsw_rt["step_time_us"],
            "steps": fsw_rt["steps"], "steps_without_sample": fsw_rt["steps_without_sample"],
            "samples_superseded": fsw_rt["samples_superseded"], "late_periods_sim": sim_rt["late_periods"],
        }
    return result


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.bench.processes``: print the benchmark (text, or ``--json``)."""
    parser = argparse.ArgumentParser(prog="python -m sitl.bench.processes", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=str(SEED_SCENARIO), help="scenario TOML (default the seed study)")
    parser.add_argument("--gains", default=None, help="gain table (default: build the default table)")
    parser.add_argument("--realtime-seconds", type=float, default=10.0,
                        help="length of the real-time jitter run (0: skip; default 10)")
    parser.add_argument("--timeout", type=float, default=900.0, help="give up on the lockstep run after S s")
    parser.add_argument("--workdir", default=None, help="keep the processes' files here (default: a temp dir)")
    parser.add_argument("--json", action="store_true", help="print the numbers as JSON")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="vfa-bench-") as temporary:
        workdir = Path(args.workdir or temporary)
        gains = gain_table_file(args.gains, workdir)
        try:
            result = benchmark(Path(args.scenario), gains, workdir, args.realtime_seconds, args.timeout)
        except RuntimeError as error:
            print(f"bench_processes: {error}", file=sys.stderr)
            return EXIT_FAILED
    if args.json:
        print(json.dumps(result, indent=2))
        return EXIT_OK
    print_table(result)
    return EXIT_OK


def print_table(result: dict[str, Any]) -> None:
    """The benchmark as a human-readable table."""
    lockstep = result["lockstep"]
    print(f"lockstep: {lockstep['sim_time_s']:g} s simulated in {lockstep['wall_time_s']:.2f} s wall = "
          f"{lockstep['speed_factor']:.1f}x real time (target {TARGET_SPEED_FACTOR:g}x); {lockstep['steps']} steps, "
          f"{lockstep['resends']} resends")
    rows = [("controller step (sample in -> surfaces)", lockstep["control_compute_us"]),
            ("fsw: sample in -> answer handed to the socket", lockstep["control_step_us"]),
            ("fsw: whole control group incl. telemetry", lockstep["control_cycle_us"]),
            ("plant step (Plant.advance, one period)", result.get("plant_step_us"))]
    print(f"  {'step time, us':48s} {'p50':>8s} {'p99':>8s} {'max':>9s}")
    for name, series in rows:
        if series:
            print(f"  {name:48s} {series['p50']:8.0f} {series['p99']:8.0f} {series.get('max', float('nan')):9.0f}")
    per_period = result.get("per_period_us")
    if per_period:
        print(f"  wall time per period: {per_period['period_us']:.0f} us; simulator (means): "
              + ", ".join(f"{name} {value:.0f}" for name, value in per_period["sim"].items())
              + "; flight software (medians): " + ", ".join(f"{name} {value:.0f}"
                                                            for name, value in per_period["fsw"].items()))
    machine = result.get("machine")
    if machine:
        print(f"  machine speed around the run: Python loop {machine['python_loop_ns']:.0f} ns/iteration, compiled "
              f"{machine['compiled_loop_ns']:.2f} ns/iteration; no logger subscribed (vfa-sitl run logs)")
    rss = result.get("peak_rss_mb") or {}
    print("  peak RSS, MB: " + ", ".join(f"{name} {'-' if value is None else f'{value:.0f}'}"
                                          for name, value in rss.items()))
    if "realtime" in result:
        realtime = result["realtime"]
        jitter = realtime["wake_up_jitter_us"] or {}
        print(f"real time ({realtime['sim_time_s']:g} s): wake-up jitter p50 {jitter.get('p50', 0):.0f} us, "
              f"p99 {jitter.get('p99', 0):.0f} us, max {jitter.get('max', 0):.0f} us; overruns "
              f"{realtime['overruns']}, periods without a new sample {realtime['steps_without_sample']}, "
              f"superseded samples {realtime['samples_superseded']}")


__all__ = ["ProcessPair", "benchmark", "free_udp_port", "main", "peak_rss_mb_of", "print_table", "run_pair"]

if __name__ == "__main__":
    raise SystemExit(main())

