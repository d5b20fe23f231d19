"""`vfa-sitl`: the launcher. Runs a scenario in-process (plant and controller in one process, no
sockets) or through the real SITL processes (simulator, flight software, logger), the seed study,
and the speed benchmarks."""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

from fsw.design.errors import DesignCheckError
from fsw.gain_table import GainTableError
from fsw.gcs import DEFAULT_GCS_ADDRESS
from fsw.run_config import DEFAULT_CONTROLLER, DEFAULT_ENGINE, ENGINES
from ground.live import DEFAULT_PORT as DEFAULT_LIVE_PORT
from proto.channels import CHANNEL_AZ, CONTROLLER_MODES
from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_USAGE, path_error
from proto.scenario import ScenarioError, check_uncertainty_scale, load_scenario
from sitl.analysis.metrics import json_safe, wall_times
from sitl.run.gain_files import resolve_gain_table


def cmd_run(args) -> int:
    scenario = load_scenario(args.scenario)
    if args.actuator_tau is not None and not (math.isfinite(args.actuator_tau) and args.actuator_tau > 0):
        raise ScenarioError(f"--actuator-tau must be > 0 s, got {args.actuator_tau}")
    out_dir = Path(args.out) if args.out else None
    created_out = out_dir is not None and not out_dir.exists()
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)   # an unusable --out fails before any work
    try:
        gains_path, table = resolve_gain_table(args.gains, out_dir, args.json)
    except BaseException:
        # issue 25, item 18: a run refused before it flies leaves nothing behind (a flight that fails
        # keeps its log and process outputs: they are the evidence, and the error names them)
        if created_out:
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
    if not args.inprocess:
        from sitl.run.launcher import run_processes

        summary = run_processes(scenario, args.scenario, gains_path, args.controller, args.actuator_tau,
                                out_dir, progress=not args.json and sys.stderr.isatty(), plot=args.plot,
                                insecure=args.insecure)
    else:
        from sitl.run.inprocess import run_inprocess

        result = run_inprocess(scenario, list(table.points), controller=args.controller,
                               actuator_tau_s=args.actuator_tau, progress=not args.json and sys.stderr.isatty(),
                               engine=args.engine)
        summary = dict(result.summary)
        summary["mode"] = "inprocess"
        summary["gain_table"] = str(Path(gains_path).resolve())
        summary.update(wall_times(summary["wall_time_s"], summary["setup_time_s"], summary["sim_time_s"]))
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "summary.json").write_text(json.dumps(json_safe(summary), indent=2))
            if args.plot:
                from ground.plots import plot_adaptation, plot_tracking

                label = f"{summary['controller']}, tau = {summary['actuator_tau_s']:g} s"
                plot_tracking({label: result.trace}, out_dir / "tracking.png", scenario.name)
                plot_adaptation({label: result.trace}, out_dir / "adaptation.png", scenario.name)
                summary["plots"] = [str(out_dir / "tracking.png"), str(out_dir / "adaptation.png")]
    assumptions = summary.get("assumptions", {})
    if assumptions and not assumptions.get("holds", True):
        failed = [name for name, ok in assumptions["checks"].items() if not ok]
        print(f"vfa-sitl run: warning: the scenario's truth is outside the adaptive law's assumptions "
              f"(seed Assumptions 5-6): {', '.join(failed)} (summary 'assumptions')", file=sys.stderr)
    print(json.dumps(json_safe(summary), allow_nan=False) if args.json else _human(summary))
    return EXIT_OK


def _human(summary: dict) -> str:
    lines = []
    for k, unit in HUMAN_SUMMARY_KEYS:
        if k in summary and summary[k] is not None:
            v = summary[k]
            text = f"{v:.4g}" if isinstance(v, float) else str(v)
            lines.append(f"{k:>28s}: {text}{' ' + unit if unit else ''}")
    return "\n".join(lines)


#: What the human summary of ``run`` shows, with units (issue 25, item 11: every value printed for a
#: person carries its unit; summary.json holds everything, its keys named by unit).
HUMAN_SUMMARY_KEYS = (
    ("mode", ""), ("controller", ""), ("actuator_tau_s", "s"), ("sim_time_s", "s"), ("wall_time_s", "s"),
    ("setup_wall_time_s", "s"), ("speed_factor_flight", "x real time"),
    ("speed_factor_including_setup", "x real time"), ("diverged", ""), ("divergence_reason", ""),
    ("az_rms_error", "ft/s^2"), ("az_peak_error", "ft/s^2"), ("eta_max_error_deg", "deg"),
    ("eta_peak_error_deg", "deg"), ("actuator_model", ""), ("uncertainty_scale", "x the seed's Theta_p*"),
    ("law_substeps", "per control step"), ("log", ""), ("log_latest", ""), ("plots", ""))


def _human_up(result: dict) -> str:
    """The short human summary of ``up`` (its JSON with ``--json``)."""
    lines = [f"vfa-sitl up: {'ended' if result['ok'] else 'FAILED'}: {result['ended_by']} after "
             f"{result['wall_time_s']:.1f} s", f"  log: {result['log']}"]
    if result.get("log_latest"):
        lines.append(f"  latest log: {result['log_latest']}")
    if result.get("log_unchecked_reason"):
        lines.append(f"  log not checked: {result['log_unchecked_reason']}")
    lines.append(f"  outputs: {result['out']}")
    return "\n".join(lines)


#: Scenarios the study also flies with the three controllers (issue 8).
STUDY_EXTRA_SCENARIOS = ("scenarios/effectiveness-loss.toml", "scenarios/multi-trim.toml")
#: Scenarios the study also flies with the snapshot margins (issue 23: the margins at both scales).
STUDY_MARGIN_SCENARIOS = ("scenarios/seed-fig1-calibrated.toml",)
#: rd1 at its best rates of the adaptation sweep (docs/study/adaptation-sweep/README.md: the gamma_scale,
#: modification "none", with the lowest median A_z RMS error over the sweep's cells at the Fig. 1 scale).
STUDY_RD1_BEST_OVERRIDE = (("gamma_scale", 0.3),)


def cmd_study(args) -> int:
    from sitl.analysis.study import run_study

    scenario = load_scenario(args.scenario)
    if args.uncertainty_scale is not None:   # the scenario files' range (issue 25, item 17)
        scenario = replace(scenario, uncertainty_scale=check_uncertainty_scale(args.uncertainty_scale,
                                                                               "--uncertainty-scale"))
    out_dir = Path(args.out)
    extra = tuple(load_scenario(path) for path in (args.also if args.also is not None else STUDY_EXTRA_SCENARIOS))
    gains_path, table = resolve_gain_table(args.gains, out_dir, False)
    margins = tuple(load_scenario(path) for path in (args.margins_also if args.margins_also is not None
                                                     else STUDY_MARGIN_SCENARIOS))
    result = run_study(scenario, table, list(table.points), out_dir, extra_scenarios=extra, engine=args.engine,
                       margin_scenarios=margins, rd1_override=STUDY_RD1_BEST_OVERRIDE)
    print((out_dir / "study.md").read_text())
    print(f"study written to {out_dir} (study.json, study.md, fig1-*.png, fig2-*.png, fig3-*.png, one PNG per "
          f"extra scenario); gains {gains_path}", file=sys.stderr)
    return EXIT_OK if result else EXIT_FAILED


def _float_list(text: str, flag: str, positive: bool = True) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ScenarioError(f"{flag} must be comma-separated numbers, got {text!r}") from exc
    if not values or not all(math.isfinite(v) and (v > 0 or (not positive and v >= 0)) for v in values):
        raise ScenarioError(f"{flag} must be comma-separated {'positive' if positive else 'non-negative'} "
                            f"numbers, got {text!r}")
    return values


def cmd_map(args) -> int:
    """Robustness map: scale x tau x controller (sitl/analysis/robustness.py)."""
    from sitl.analysis.robustness import CONTROLLERS, map_runs, run_grid, write_map

    scenario = load_scenario(args.scenario)
    scales = [check_uncertainty_scale(scale, "--scales") for scale in _float_list(args.scales, "--scales",
                                                                                   positive=False)]
    taus = _float_list(args.taus, "--taus")
    controllers = [c for c in args.controllers.split(",") if c]
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ScenarioError(f"--controllers must be a comma-separated subset of {CONTROLLERS}, "
                            f"got {args.controllers!r}")
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > scenario.evaluation_start_s):
            raise ScenarioError(f"--duration must exceed the evaluation start {scenario.evaluation_start_s} s, "
                                f"got {args.duration}")
        scenario = replace(scenario, duration_s=args.duration)
    _, table = resolve_gain_table(args.gains, None, True)
    t0 = time.perf_counter()
    rows = run_grid(scenario, list(table.points), map_runs(scales, taus, controllers), args.workers,
                    progress=not args.json)
    result = write_map(rows, Path(args.out), scenario, table.content_sha256, wall_time_s=time.perf_counter() - t0)
    if args.json:
        print(json.dumps(json_safe(result), indent=2))
    else:
        print((Path(args.out) / "robustness-map.md").read_text())
        print(f"map written to {args.out} (robustness-map.json, .md, .png)", file=sys.stderr)
    return EXIT_OK


def cmd_sensitivity(args) -> int:
    """rd2 over the scale for several sub-step counts and modifications (sitl/analysis/robustness.py)."""
    from proto.adaptation import MODIFICATIONS
    from sitl.analysis.robustness import run_grid, sensitivity_markdown, sensitivity_runs

    scenario = load_scenario(args.scenario)
    scales = [check_uncertainty_scale(scale, "--scales") for scale in _float_list(args.scales, "--scales",
                                                                                   positive=False)]
    taus = _float_list(args.taus, "--taus")
    substeps: list[int | None] = []
    for text in args.substeps.split(","):
        if text == "auto":
            substeps.append(None)
        elif text.isdigit() and 1 <= int(text) <= 1000:
            substeps.append(int(text))
        else:
            raise ScenarioError(f"--substeps must be 'auto' or integers in [1, 1000], got {text!r}")
    modifications = args.modifications.split(",")
    bad = [m for m in modifications if m not in MODIFICATIONS]
    if bad:
        raise ScenarioError(f"--modifications must be a subset of {MODIFICATIONS}, got {bad}")
    _, table = resolve_gain_table(args.gains, None, True)
    rows = run_grid(scenario, list(table.points), sensitivity_runs(scales, substeps, modifications, taus),
                    args.workers, progress=not args.json)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"Sensitivity of rd2: {scenario.name}, actuator model {scenario.actuator_model}"
    (out / "sensitivity.json").write_text(json.dumps(json_safe({"scenario": scenario.name, "runs": rows}), indent=2))
    (out / "sensitivity.md").write_text(sensitivity_markdown(rows, title))
    if args.json:
        print(json.dumps(json_safe(rows), indent=2))
    else:
        print((out / "sensitivity.md").read_text())
    return EXIT_OK


def cmd_bench(args) -> int:
    seed = str(Path(__file__).resolve().parents[1] / "scenarios" / "seed-fig1.toml")
    other = next((flag for flag, given in (("--realtime", args.realtime), ("--campaign", args.campaign),
                                           ("--processes", args.processes)) if given), None)
    if other is not None and args.uncertainty_scale is not None:   # it was ignored there, silently
        raise ScenarioError(f"--uncertainty-scale applies to the in-process benchmark only, not with {other}, "
                            f"got {args.uncertainty_scale}")
    if args.realtime:
        from sitl.bench.realtime import main as bench_realtime_main

        argv = ["--duration", f"{args.duration:g}"] + (["--json"] if args.json else [])
        if args.gains:
            argv += ["--gains", args.gains]
        return bench_realtime_main(argv)
    if args.campaign:
        from sitl.bench.campaign import main as bench_campaign_main

        argv = (["--json"] if args.json else []) + (["--gains", args.gains] if args.gains else [])
        return bench_campaign_main(argv)
    if args.processes:
        from sitl.bench.processes import main as bench_processes_main

        argv = ["--scenario", args.scenario or seed, "--realtime-seconds", "0"] + (["--json"] if args.json else [])
        if args.gains:
            argv += ["--gains", args.gains]
        return bench_processes_main(argv)
    from sitl.bench.inprocess import format_table, run_benchmark

    scenario = load_scenario(args.scenario or seed)
    if args.uncertainty_scale is not None:   # the scenario files' range (issue 25, item 17)
        scenario = replace(scenario, uncertainty_scale=check_uncertainty_scale(args.uncertainty_scale,
                                                                               "--uncertainty-scale"))
    if args.reference_seconds is not None and not (math.isfinite(args.reference_seconds)
                                                   and args.reference_seconds >= 0):
        raise ScenarioError(f"--reference-seconds must be >= 0, got {args.reference_seconds}")
    _, table = resolve_gain_table(args.gains, None, True)
    result = run_benchmark(scenario, list(table.points), args.controller, reference_seconds=args.reference_seconds,
                           with_scaling=args.scaling)
    print(json.dumps(json_safe(result), indent=2) if args.json else format_table(result))
    return EXIT_OK


def cmd_up(args) -> int:
    from sitl.run.launcher import run_up

    scenario = load_scenario(args.scenario)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ScenarioError(f"--duration must be > 0 s, got {args.duration}")
    out_dir = Path(args.out)
    gains_path, _ = resolve_gain_table(args.gains, out_dir, False)
    if args.live_port is not None and not 0 <= args.live_port <= 65535:
        raise ScenarioError(f"--live-port must be 0..65535, got {args.live_port}")
    live_port = DEFAULT_LIVE_PORT if args.live_port is None else args.live_port
    result = run_up(scenario, args.scenario, gains_path, args.controller, args.duration, out_dir, args.play_commands,
                    insecure=args.insecure, live_port=None if args.no_live else live_port,
                    gcs=None if args.no_gcs else args.gcs, live_port_fallback=args.live_port is None,
                    gcs_unsigned_loopback=args.gcs_unsigned_loopback, progress=not args.json and sys.stderr.isatty())
    # issue 25, item 7: one error line on stderr; the JSON only with --json, a short summary otherwise
    if not result["ok"]:
        print(f"vfa-sitl up: error: {result['error']}", file=sys.stderr, flush=True)
    print(json.dumps(result, allow_nan=False) if args.json else _human_up(result), flush=True)
    return EXIT_OK if result["ok"] else EXIT_FAILED


def cmd_secrets(args) -> int:
    """Fresh deployment credentials (docker compose: Docker secrets; docs/security.md)."""
    from sitl.run.session import write_deployment_secrets

    written = write_deployment_secrets(Path(args.out))
    print(json.dumps({"secrets": [str(path) for path in written]}))
    print(f"vfa-sitl secrets: wrote {len(written)} files to {args.out} (a 0700 directory; the files 0644, for the "
          "containers' user); `docker compose up` reads them", file=sys.stderr)
    return EXIT_OK


def cmd_reference(args) -> int:
    """The fixed-step loop against its continuous-time reference on a whole scenario."""
    import numpy as np

    from fsw.control.flight_controller import ControllerConfig
    from sitl.analysis.continuous import run_continuous
    from sitl.run.inprocess import run_inprocess

    scenario = load_scenario(args.scenario)
    if args.rate is not None:
        if not (math.isfinite(args.rate) and 10.0 <= args.rate <= 2000.0):
            raise ScenarioError(f"--rate must be in [10, 2000] Hz, got {args.rate}")
        scenario = replace(scenario, control_rate_hz=args.rate, internal_step_s=min(scenario.internal_step_s,
                                                                                    1.0 / args.rate))
    if args.uncertainty_scale is not None:   # the scenario files' range (issue 25, item 17)
        scenario = replace(scenario, uncertainty_scale=check_uncertainty_scale(args.uncertainty_scale,
                                                                               "--uncertainty-scale"))
    if args.duration is not None:
        if not (math.isfinite(args.duration) and 0.0 < args.duration <= scenario.duration_s):
            raise ScenarioError(f"--duration must be in (0, {scenario.duration_s}] s, got {args.duration}")
        scenario = replace(scenario, duration_s=args.duration,
                           evaluation_start_s=min(scenario.evaluation_start_s, 0.5 * args.duration))
    _, table = resolve_gain_table(args.gains, None, True)
    # The continuous reference has no surface limits: --no-surface-limit removes the controller's too.
    config = ControllerConfig(surface_limit_rad=None) if args.no_surface_limit else None
    discrete = run_inprocess(scenario, list(table.points), controller=args.controller,
                             actuator_tau_s=args.actuator_tau, controller_config=config,
                             linear_plant=args.linear_plant)
    if discrete.summary["diverged"]:
        raise ScenarioError("the fixed-step run diverged: compare only runs that stay in the envelope")
    t0 = time.perf_counter()
    ref = run_continuous(scenario, discrete.controller, args.controller or scenario.controller, args.actuator_tau,
                         rtol=args.rtol, atol=args.rtol * 1e-2, sample_step_s=1.0 / scenario.control_rate_hz,
                         linear_plant=args.linear_plant)
    n = min(ref["az"].size, discrete.trace["az"].size)
    diff = ref["az"][:n] - discrete.trace["az"][:n]
    az_events = [e.value for e in scenario.commands if e.channel == CHANNEL_AZ]
    steps = [abs(b - a) for a, b in zip(az_events[:-1], az_events[1:], strict=True)]
    step = max(steps) if steps else 1.0
    rms = float(np.sqrt(np.mean(diff ** 2)))
    print(json.dumps({"scenario": scenario.name, "controller": discrete.summary["controller"],
                      "actuator_tau_s": discrete.summary["actuator_tau_s"], "control_rate_hz": scenario.control_rate_hz,
                      "samples": int(n), "az_rms_difference": rms, "az_max_difference": float(np.max(np.abs(diff))),
                      "largest_az_step": step, "rms_difference_percent_of_step": 100.0 * rms / step,
                      "reference_rtol": args.rtol, "reference_wall_time_s": time.perf_counter() - t0,
                      "linear_plant": args.linear_plant, "uncertainty_scale": scenario.uncertainty_scale,
                      "law_substeps": discrete.summary["law_substeps"]}))
    return EXIT_OK


INSECURE_WARNING = ("warning: --insecure: Zenoh without authentication and MAVLink without signing; any local "
                    "process can read, forge and command (docs/security.md)")
INSECURE_HELP = ("no MAVLink signing and no Zenoh authentication/ACL (warns; the session still has its own ports "
                 "and namespace; docs/security.md)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vfa-sitl", description="VFA SITL launcher")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario end to end")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controller", choices=CONTROLLER_MODES, default=None,
                   help="override the scenario's controller")
    p.add_argument("--actuator-tau", type=float, default=None, help="true actuator time constant (s)")
    p.add_argument("--gains", default=None, help="gain table file (default: the default table, built once and "
                   "cached by its inputs; VFA_CACHE_DIR sets the cache directory)")
    p.add_argument("--inprocess", action="store_true", help="plant and controller in this process, no sockets")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                   help="--inprocess: the compiled kernels (default) or the pure-Python reference (same numbers)")
    p.add_argument("--out", default=None, help="directory for the summary, plots, log and gain table")
    p.add_argument("--plot", action="store_true", help="write PNG plots into --out")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (no progress bar)")
    p.add_argument("--insecure", action="store_true", help=INSECURE_HELP)
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("up", help="the SITL processes in real time, for the ground CLI")
    # The interactive default is the margin-calibrated study, flown by every controller: in real time a loaded
    # host's overruns and failsafe entries (trim surfaces) are survivable there, and not at the Fig. 1 scale,
    # where the t = 0 loop is unstable (issue 23: a -1.25 ft/s^2 step 2.4 s in, 88 overruns, 3 failsafe
    # entries, left the envelope at 9.5 s). `vfa-sitl up scenarios/seed-fig1.toml` flies the Fig. 1 scenario.
    p.add_argument("scenario", nargs="?", default="scenarios/seed-fig1-calibrated.toml",
                   help="scenario (default: the margin-calibrated seed study, scenarios/seed-fig1-calibrated.toml, "
                   "which every controller flies; scenarios/seed-fig1.toml is the paper's Fig. 1)")
    p.add_argument("--controller", choices=CONTROLLER_MODES, default=None)
    p.add_argument("--gains", default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after S wall-clock seconds")
    p.add_argument("--out", default="runs/up", help="directory for the log and process outputs")
    p.add_argument("--play-commands", action="store_true", help="also play the scenario's command sequence")
    p.add_argument("--insecure", action="store_true",
                   help=f"{INSECURE_HELP}; the ground-station link unsigned too, parameter commands accepted "
                   "from loopback (as --gcs-unsigned-loopback)")
    p.add_argument("--live-port", type=int, default=None, metavar="PORT",
                   help=f"the Foxglove live view on ws://127.0.0.1:PORT (default {DEFAULT_LIVE_PORT}, or a free port "
                        "if that one is in use; 0: a free port)")
    p.add_argument("--no-live", action="store_true", help="no Foxglove live view (vfa-ground live)")
    p.add_argument("--gcs", default=DEFAULT_GCS_ADDRESS, metavar="udp:HOST:PORT",
                   help="where the flight software streams MAVLink to a ground station "
                        f"(default {DEFAULT_GCS_ADDRESS}, where QGroundControl and MAVProxy listen); signed with "
                        "the session's key, its passphrase in OUT/gcs-signing.passphrase, and only signed parameter "
                        "commands are accepted (docs/ground-station.md)")
    p.add_argument("--no-gcs", action="store_true", help="no MAVLink ground-station endpoint")
    # issue 25, item 1: the unsigned convenience only when asked for (--insecure implies it: nothing is signed then)
    p.add_argument("--gcs-unsigned-loopback", action="store_true",
                   help="the ground-station link unsigned, parameter commands accepted from loopback: any process "
                        "on this machine can command (warns; --insecure does the same)")
    p.add_argument("--json", action="store_true", help="print the session's summary as JSON (default: a short "
                   "human summary)")
    p.set_defaults(func=cmd_up)
    p = sub.add_parser("secrets", help="fresh MAVLink key, Zenoh passwords and router config for docker compose")
    p.add_argument("out", nargs="?", default="secrets", help="directory (default: ./secrets, what compose reads)")
    p.set_defaults(func=cmd_secrets)
    p = sub.add_parser("study", help="the seed's study: 3 controllers x tau in {1.5, 4} s")
    p.add_argument("--scenario", default="scenarios/seed-fig1.toml")
    p.add_argument("--gains", default=None)
    p.add_argument("--out", default="docs/study")
    p.add_argument("--uncertainty-scale", type=float, default=None,
                   help="override the scenario's Theta_p* scale (the seed's values are 1.0)")
    p.add_argument("--also", action="append", default=None, metavar="SCENARIO",
                   help="further scenarios to fly with the three controllers (default: effectiveness-loss, multi-trim)")
    p.add_argument("--margins-also", action="append", default=None, metavar="SCENARIO",
                   help="further scenarios to fly with the snapshot margins (default: seed-fig1-calibrated)")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                   help="the compiled kernels (default) or the pure-Python reference (same numbers)")
    p.set_defaults(func=cmd_study)
    p = sub.add_parser("reference", help="fixed-step loop vs its continuous-time (Radau) reference")
    p.add_argument("scenario")
    p.add_argument("--controller", choices=CONTROLLER_MODES, default=None)
    p.add_argument("--actuator-tau", type=float, default=None)
    p.add_argument("--rate", type=float, default=None, help="control rate override (Hz)")
    p.add_argument("--rtol", type=float, default=1e-6, help="reference relative tolerance (atol = rtol / 100)")
    p.add_argument("--linear-plant", action="store_true", help="fly the linearized aircraft (both loops)")
    p.add_argument("--uncertainty-scale", type=float, default=None, help="override the Theta_p* scale")
    p.add_argument("--duration", type=float, default=None, help="compare over the first S seconds")
    p.add_argument("--no-surface-limit", action="store_true",
                   help="no surface position limit in the fixed-step controller (the reference has none)")
    p.add_argument("--gains", default=None)
    p.set_defaults(func=cmd_reference)
    p = sub.add_parser("map", help="robustness map: uncertainty scale x actuator tau x controller")
    p.add_argument("--scenario", default="scenarios/seed-fig1.toml")
    p.add_argument("--scales", default="0.1,0.2,0.3,0.5,0.75,0.95,1.0", help="comma-separated Theta_p* scales")
    p.add_argument("--taus", default="1.5,4", help="comma-separated true actuator time constants (s)")
    p.add_argument("--controllers", default=",".join(CONTROLLER_MODES))
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration (s)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the cores)")
    p.add_argument("--gains", default=None)
    p.add_argument("--out", default="docs/study")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_map)
    p = sub.add_parser("sensitivity", help="rd2 over the scale for several law sub-step counts and modifications")
    p.add_argument("--scenario", default="scenarios/seed-fig1.toml")
    p.add_argument("--scales", default="0.1,0.2,0.3,0.5,0.75,0.95,1.0")
    p.add_argument("--taus", default="1.5,4")
    p.add_argument("--substeps", default="5,auto,40", help="comma-separated counts or 'auto'")
    p.add_argument("--modifications", default="none,dead-zone,e-modification")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--gains", default=None)
    p.add_argument("--out", default="docs/study")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sensitivity)
    p = sub.add_parser("bench", help="speed: in-process (compiled vs reference), --processes (lockstep SITL), "
                       "--realtime (wake-up jitter)")
    p.add_argument("--scenario", default=None, help="scenario (default: the seed study)")
    p.add_argument("--processes", action="store_true", help="the lockstep SITL processes: speed factor, step times")
    p.add_argument("--campaign", action="store_true", help="campaign throughput on Dask with 1 and 2 workers, "
                   "scheduler cost per task, result size, and a 10,000-run projection (python -m sitl.bench.campaign "
                   "for its options)")
    p.add_argument("--realtime", action="store_true",
                   help="the real-time processes at 100 Hz against a CPU-bound competitor: wake-up jitter")
    p.add_argument("--duration", type=float, default=60.0, help="--realtime: seconds of real time (default 60)")
    p.add_argument("--gains", default=None)
    p.add_argument("--controller", choices=CONTROLLER_MODES, default=DEFAULT_CONTROLLER)
    p.add_argument("--uncertainty-scale", type=float, default=None,
                   help="override the scenario's Theta_p* scale")
    p.add_argument("--reference-seconds", type=float, default=None,
                   help="in-process: simulated seconds of the Python reference run (default: the whole scenario)")
    p.add_argument("--scaling", action="store_true",
                   help="in-process: also the cost by control rate (50-500 Hz) and by gain-table size")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_bench)
    from sitl.campaign.cli import add_parsers
    from sitl.regress.cli import add_parser as add_regress_parser

    add_parsers(sub)
    add_regress_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run" and args.plot and not args.out:
        parser.error("--plot needs --out DIR")
    if getattr(args, "insecure", False) and args.command not in ("campaign", "regress"):   # they warn themselves
        print(f"vfa-sitl {args.command}: {INSECURE_WARNING}", file=sys.stderr)
    from sitl.run.launcher import LaunchError

    try:
        return int(args.func(args))
    except LaunchError as exc:
        print(f"vfa-sitl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:   # a path: unwritable --out, a directory given as a file, ...
        print(f"vfa-sitl {args.command}: error: {path_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except (ScenarioError, GainTableError, DesignCheckError, ValueError, RuntimeError) as exc:
        print(f"vfa-sitl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
