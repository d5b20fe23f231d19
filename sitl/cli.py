"""`vfa-sitl`: the launcher. Runs a scenario in-process (plant and controller in one process, no
sockets) or through the real SITL processes (simulator, flight software, logger), the seed study,
and the speed benchmarks."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from fsw.control.gains import points_from_table
from fsw.design.errors import DesignCheckError
from fsw.design.gain_table import GainTableError, build_gain_table, load_gain_table, write_gain_table
from proto.scenario import ScenarioError, load_scenario


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def resolve_gain_table(gains: str | None, out_dir: Path | None, quiet: bool):
    """Load ``gains`` (validated), or build the default table and write it where the run's files go
    (the flight software always runs on a validated file)."""
    if gains is None:
        if not quiet:
            print("building the default gain table ...", file=sys.stderr, flush=True)
        table = build_gain_table()
        target_dir = out_dir if out_dir is not None else Path(tempfile.mkdtemp(prefix="vfa-gains-"))
        target_dir.mkdir(parents=True, exist_ok=True)
        gains = str(target_dir / "gain-table.json")
        write_gain_table(table, gains)
    return gains, load_gain_table(gains)


def cmd_run(args) -> int:
    scenario = load_scenario(args.scenario)
    if args.actuator_tau is not None and not (math.isfinite(args.actuator_tau) and args.actuator_tau > 0):
        raise ScenarioError(f"--actuator-tau must be > 0 s, got {args.actuator_tau}")
    out_dir = Path(args.out) if args.out else None
    gains_path, table = resolve_gain_table(args.gains, out_dir, args.json)
    if not args.inprocess:
        from sitl.launcher import run_processes

        summary = run_processes(scenario, args.scenario, gains_path, args.controller, args.actuator_tau,
                                out_dir, progress=not args.json and sys.stderr.isatty(), plot=args.plot)
    else:
        from sitl.inprocess import run_inprocess

        result = run_inprocess(scenario, points_from_table(table), controller=args.controller,
                               actuator_tau_s=args.actuator_tau, progress=not args.json and sys.stderr.isatty())
        summary = dict(result.summary)
        summary["mode"] = "inprocess"
        summary["gain_table"] = gains_path
        summary["speed_factor"] = summary["sim_time_s"] / max(summary["wall_time_s"], 1e-9)
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2))
            if args.plot:
                from sitl.plots import plot_adaptation, plot_tracking

                label = f"{summary['controller']}, tau = {summary['actuator_tau_s']:g} s"
                plot_tracking({label: result.trace}, out_dir / "tracking.png", scenario.name)
                plot_adaptation({label: result.trace}, out_dir / "adaptation.png", scenario.name)
                summary["plots"] = [str(out_dir / "tracking.png"), str(out_dir / "adaptation.png")]
    print(json.dumps(_json_safe(summary)) if args.json else _human(summary))
    return 0


def _human(summary: dict) -> str:
    keys = ("mode", "controller", "actuator_tau_s", "sim_time_s", "wall_time_s", "speed_factor", "diverged",
            "divergence_reason", "az_rms_error", "eta_max_error_deg", "az_peak_error", "log", "plots")
    lines = []
    for k in keys:
        if k in summary:
            v = summary[k]
            lines.append(f"{k:>20s}: {v:.4g}" if isinstance(v, float) else f"{k:>20s}: {v}")
    return "\n".join(lines)


def cmd_study(args) -> int:
    from sitl.study import run_study

    scenario = load_scenario(args.scenario)
    if args.uncertainty_scale is not None:
        if not math.isfinite(args.uncertainty_scale):
            raise ScenarioError(f"--uncertainty-scale must be finite, got {args.uncertainty_scale}")
        scenario = replace(scenario, uncertainty_scale=args.uncertainty_scale)
    out_dir = Path(args.out)
    gains_path, table = resolve_gain_table(args.gains, out_dir, False)
    result = run_study(scenario, table, points_from_table(table), out_dir)
    print((out_dir / "study.md").read_text())
    print(f"study written to {out_dir} (study.json, study.md, fig1-*.png, fig2-*.png); gains {gains_path}",
          file=sys.stderr)
    return 0 if result else 1


def cmd_bench(args) -> int:
    if args.processes:
        from sitl.bench_processes import main as bench_processes_main

        argv = ["--scenario", args.scenario if args.scenario_given else
                str(Path(__file__).resolve().parents[1] / "scenarios" / "seed-fig1-scale0.15.toml")]
        if args.gains:
            argv += ["--gains", args.gains]
        return bench_processes_main(argv)
    from sitl.bench import run_benchmark

    scenario = load_scenario(args.scenario or "scenarios/seed-fig1.toml")
    if args.uncertainty_scale is not None:
        scenario = replace(scenario, uncertainty_scale=args.uncertainty_scale)
    _, table = resolve_gain_table(args.gains, None, True)
    print(json.dumps(run_benchmark(scenario, points_from_table(table), args.controller), indent=2))
    return 0


def cmd_up(args) -> int:
    from sitl.launcher import run_up

    scenario = load_scenario(args.scenario)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ScenarioError(f"--duration must be > 0 s, got {args.duration}")
    out_dir = Path(args.out)
    gains_path, _ = resolve_gain_table(args.gains, out_dir, False)
    result = run_up(scenario, args.scenario, gains_path, args.controller, args.duration, out_dir, args.play_commands)
    print(json.dumps(result))
    return 0 if result["ended_by"].startswith(("signal", "duration", "scenario")) else 1


def cmd_reference(args) -> int:
    """The fixed-step loop against its continuous-time reference on a whole scenario."""
    import numpy as np

    from sitl.continuous import run_continuous
    from sitl.inprocess import run_inprocess

    scenario = load_scenario(args.scenario)
    if args.rate is not None:
        if not (math.isfinite(args.rate) and 10.0 <= args.rate <= 2000.0):
            raise ScenarioError(f"--rate must be in [10, 2000] Hz, got {args.rate}")
        scenario = replace(scenario, control_rate_hz=args.rate, internal_step_s=min(scenario.internal_step_s,
                                                                                    1.0 / args.rate))
    _, table = resolve_gain_table(args.gains, None, True)
    discrete = run_inprocess(scenario, points_from_table(table), controller=args.controller,
                             actuator_tau_s=args.actuator_tau)
    if discrete.summary["diverged"]:
        raise ScenarioError("the fixed-step run diverged: compare only runs that stay in the envelope")
    t0 = time.perf_counter()
    ref = run_continuous(scenario, discrete.controller, args.controller or scenario.controller, args.actuator_tau,
                         rtol=args.rtol, atol=args.rtol * 1e-2, sample_step_s=1.0 / scenario.control_rate_hz)
    n = min(ref["az"].size, discrete.trace["az"].size)
    diff = ref["az"][:n] - discrete.trace["az"][:n]
    az_events = [e.value for e in scenario.commands if e.channel == "az"]
    steps = [abs(b - a) for a, b in zip(az_events[:-1], az_events[1:], strict=True)]
    step = max(steps) if steps else 1.0
    rms = float(np.sqrt(np.mean(diff ** 2)))
    print(json.dumps({"scenario": scenario.name, "controller": discrete.summary["controller"],
                      "actuator_tau_s": discrete.summary["actuator_tau_s"], "control_rate_hz": scenario.control_rate_hz,
                      "samples": int(n), "az_rms_difference": rms, "az_max_difference": float(np.max(np.abs(diff))),
                      "largest_az_step": step, "rms_difference_percent_of_step": 100.0 * rms / step,
                      "reference_rtol": args.rtol, "reference_wall_time_s": time.perf_counter() - t0}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vfa-sitl", description="VFA SITL launcher")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario end to end")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--controller", choices=("baseline", "rd1", "rd2"), default=None,
                   help="override the scenario's controller")
    p.add_argument("--actuator-tau", type=float, default=None, help="true actuator time constant (s)")
    p.add_argument("--gains", default=None, help="gain table file (default: build the default table)")
    p.add_argument("--inprocess", action="store_true", help="plant and controller in this process, no sockets")
    p.add_argument("--out", default=None, help="directory for the summary, plots, log and gain table")
    p.add_argument("--plot", action="store_true", help="write PNG plots into --out")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (no progress bar)")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("up", help="the SITL processes in real time, for the ground CLI")
    p.add_argument("scenario", nargs="?", default="scenarios/seed-fig1-scale0.15.toml",
                   help="scenario (default: the flyable scale-0.15 seed study)")
    p.add_argument("--controller", choices=("baseline", "rd1", "rd2"), default=None)
    p.add_argument("--gains", default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after S wall-clock seconds")
    p.add_argument("--out", default="runs/up", help="directory for the log and process outputs")
    p.add_argument("--play-commands", action="store_true", help="also play the scenario's command sequence")
    p.set_defaults(func=cmd_up)
    p = sub.add_parser("study", help="the seed's study: 3 controllers x tau in {1.5, 4} s")
    p.add_argument("--scenario", default="scenarios/seed-fig1.toml")
    p.add_argument("--gains", default=None)
    p.add_argument("--out", default="docs/study")
    p.add_argument("--uncertainty-scale", type=float, default=None,
                   help="override the scenario's Theta_p* scale (the seed's values are 1.0)")
    p.set_defaults(func=cmd_study)
    p = sub.add_parser("reference", help="fixed-step loop vs its continuous-time (Radau) reference")
    p.add_argument("scenario")
    p.add_argument("--controller", choices=("baseline", "rd1", "rd2"), default=None)
    p.add_argument("--actuator-tau", type=float, default=None)
    p.add_argument("--rate", type=float, default=None, help="control rate override (Hz)")
    p.add_argument("--rtol", type=float, default=1e-6, help="reference relative tolerance (atol = rtol / 100)")
    p.add_argument("--gains", default=None)
    p.set_defaults(func=cmd_reference)
    p = sub.add_parser("bench", help="speed factor and controller step time (in-process, or --processes)")
    p.add_argument("--scenario", default=None)
    p.add_argument("--processes", action="store_true",
                   help="the lockstep SITL processes (speed factor, step time, real-time wake-up jitter)")
    p.add_argument("--gains", default=None)
    p.add_argument("--controller", choices=("baseline", "rd1", "rd2"), default="rd2")
    p.add_argument("--uncertainty-scale", type=float, default=0.15,
                   help="Theta_p* scale (default 0.15: at the seed's 1.0 every controller diverges near 65 s)")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run" and args.plot and not args.out:
        parser.error("--plot needs --out DIR")
    if args.command == "bench":
        args.scenario_given = args.scenario is not None
    try:
        return int(args.func(args))
    except (ScenarioError, GainTableError, DesignCheckError, ValueError, RuntimeError) as exc:
        print(f"vfa-sitl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
