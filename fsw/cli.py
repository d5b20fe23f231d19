"""`vfa-fsw` command line.

Subcommands are entries of `SUBCOMMANDS`: each has a name, a help line, a function that adds its
arguments to an argparse subparser and a handler `(args) -> exit code`. Adding one (e.g. `run`)
is one more entry; `main` needs no change.

- `design`: build the gain table (control-design.md "Gain scheduling"), `--out FILE` and/or `--json`.
- `margins`: baseline singular-value margins at one dihedral (seed Fig. 3), `--json`, `--plot FILE.png`.
- `uncertainty`: least-squares Theta, Lambda at an off-equilibrium point (seed Sec. V).
- `fig1-scale`: the uncertainty scale of scenarios/seed-fig1.toml (fsw/design/fig1_scale.py: a stated factor
  beyond the scale at which the t = 0 snapshot loop loses stability at every tau);
- `replay`: feed a run's MCAP log (sensor samples, ground commands) through the flight-software core and
  compare its surface commands with the logged ones, bit for bit (fsw/replay.py; 0 identical, 1 diverged, 2 bad input).
- `calibrate-uncertainty`: scale of the seed's Theta_p* at which the t = 0 snapshot loop has the seed's
  margins ([-4.0, 4.6] dB, +-23.8 deg), fsw/design/calibration.py; `--json`.

Exit codes: 0 success, 1 a design or validation check failed (message on stderr), 2 usage error.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from fsw import process, replay
from fsw.design.parameters import EPSILON_POLICIES
from fsw.gain_table import BS1_VARIANTS
from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_USAGE

EXIT_CHECK_FAILED = EXIT_FAILED


@dataclass(frozen=True)
class Subcommand:
    """One `vfa-fsw` subcommand."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


# ---------------------------------------------------------------- shared design options

def _add_design_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("design parameters (control-design.md defaults)")
    group.add_argument("--a1-1", type=float, dest="a1_1", help="filter coefficient a1^1 (default 0.2)")
    group.add_argument("--a1-0", type=float, dest="a1_0", help="filter coefficient a1^0 (default 1)")
    group.add_argument("--epsilon", type=float, help="fixed epsilon for every point (policy 'fixed')")
    group.add_argument("--epsilon-policy", choices=EPSILON_POLICIES,
                       help="min_transient: the smallest-transient candidate that certifies with the SPR margin "
                            "(default); uniform: margin x max minimal epsilon; per_point: margin x each point's")
    group.add_argument("--epsilon-margin", type=float, help="factor on the minimal epsilon (default 1.5)")
    group.add_argument("--epsilon-basis", choices=("nominal", "seed_uncertainty"),
                       help="minimal epsilon certifies the nominal SPR only, or also Lemma 1 at the seed's "
                            "Theta_p*, Lambda* with tau 1, 1.5, 4 s (default seed_uncertainty)")
    group.add_argument("--zero-margin", type=float, help="squared-up zeros in Re s < -margin (default 0.1)")
    group.add_argument("--s-choice", choices=("polar", "transpose"), help="S of (23) (default polar)")
    group.add_argument("--speed", type=float, dest="speed_ft_s", help="trim airspeed, ft/s (default 68)")
    group.add_argument("--altitude", type=float, dest="altitude_ft", help="trim altitude, ft (default 40000)")
    group.add_argument("--alpha", type=float, dest="alpha_deg", help="trim angle of attack, deg (default 2.8)")
    group.add_argument("--airframe", help="airframe TOML overriding the default (simulator.params)")


def _design_params(args: argparse.Namespace, **grid: float):
    from fsw.design.parameters import DesignParams

    overrides = {key: getattr(args, key) for key in
                 ("a1_1", "a1_0", "epsilon_policy", "epsilon_margin", "epsilon_basis", "zero_margin", "s_choice",
                  "speed_ft_s", "altitude_ft", "alpha_deg") if getattr(args, key, None) is not None}
    if getattr(args, "epsilon", None) is not None:
        overrides["epsilon_policy"] = "fixed"
        overrides["epsilon_fixed"] = args.epsilon
    overrides.update({k: v for k, v in grid.items() if v is not None})
    return replace(DesignParams(), **overrides)


def _airframe(args: argparse.Namespace):
    from simulator.params import load_params

    return load_params(getattr(args, "airframe", None))


# ---------------------------------------------------------------- design

def _add_design_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="write the gain table (JSON) to this file")
    parser.add_argument("--json", action="store_true", help="print {params, points} as JSON on stdout")
    parser.add_argument("--eta-min", type=float, help="first dihedral of the grid, deg (default 8)")
    parser.add_argument("--eta-max", type=float, help="last dihedral of the grid, deg (default 14)")
    parser.add_argument("--eta-step", type=float, help="grid step, deg (default 0.5)")
    parser.add_argument("--bs1-variant", choices=BS1_VARIANTS,
                        help="fictitious input of Lemma 3: the seed's relative-degree-one B_s1 (default) or the "
                             "filtered relative-degree-two one (docs/design.md)")
    _add_design_options(parser)


def _run_design(args: argparse.Namespace) -> int:
    from fsw.design.gain_table import build_gain_table
    from fsw.gain_table import table_to_document, write_gain_table

    if not args.out and not args.json:
        print("vfa-fsw design: give --out FILE and/or --json", file=sys.stderr)
        return EXIT_USAGE
    log = sys.stderr if args.json else sys.stdout
    params = _design_params(args, eta_min_deg=args.eta_min, eta_max_deg=args.eta_max, eta_step_deg=args.eta_step)
    if args.bs1_variant is not None:
        params = replace(params, bs1_variant=args.bs1_variant)
    started = time.perf_counter()
    table = build_gain_table(params, _airframe(args))
    elapsed = time.perf_counter() - started
    print(f"gain table: {len(table.points)} points, eta {table.points[0].eta_deg:g}..{table.points[-1].eta_deg:g} deg, "
          f"built in {elapsed:.2f} s, every point SPR-certified", file=log)
    print(f"{'eta_deg':>8} {'epsilon':>9} {'eps_min':>9} {'slowest squared-up zero':>26} "
          f"{'fastest CRM pole':>17} {'SPR margin':>10} {'GM dB':>15} {'PM deg':>7}", file=log)
    for p in table.points:
        z, pole = p.slowest_zero, p.fastest_crm_pole
        gm = p.baseline_margins["gain_margin_db"]
        print(f"{p.eta_deg:8.2f} {p.rd2.epsilon:9.2f} {p.rd2.epsilon_min:9.2f} {z.real:12.4f}{z.imag:+10.4f}j   "
              f"{pole.real:17.2f} {p.rd2.spr_margin:10.4f} [{gm[0]:6.1f},{gm[1]:6.1f}] "
              f"{p.baseline_margins['phase_margin_deg']:7.1f}", file=log)
    document = table_to_document(table)
    if args.out:
        digest = write_gain_table(table, args.out)
        print(f"wrote {args.out} (format {table.format_version}, sha256 {digest})", file=log)
    if args.json:
        json.dump({"params": document["params"], "points": document["points"],
                   "provenance": document["provenance"]}, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    return EXIT_OK


# ---------------------------------------------------------------- margins

def _add_margins_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--eta", type=float, required=True, help="trim dihedral, deg")
    parser.add_argument("--table", help="take the design point from this gain table (exact grid eta)")
    parser.add_argument("--json", action="store_true", help="print the margins as JSON")
    parser.add_argument("--plot", help="write sigma_min(I + L) and sigma_min(I + L^-1) to this PNG")
    parser.add_argument("--snapshot-seed", action="store_true",
                        help="also the t = 0 snapshot loop with the seed's Theta_p*, Lambda* (tau = 1.5 s)")
    _add_design_options(parser)


def _run_margins(args: argparse.Namespace) -> int:
    import numpy as np

    from fsw.design.gain_table import build_gain_table
    from fsw.design.margins import baseline_margins, nominal_adaptive_parameters, plot_margins, snapshot_margins
    from fsw.gain_table import load_gain_table

    if args.table:
        point = load_gain_table(args.table).point_at(args.eta)
    else:
        params = _design_params(args, eta_min_deg=args.eta, eta_max_deg=args.eta, eta_step_deg=1.0)
        point = build_gain_table(params, _airframe(args)).points[0]
    curves = {"baseline": baseline_margins(point.rd2)}
    if args.snapshot_seed:
        from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T

        n, m = point.rd2.B2.shape
        psi_lambda, psi_m = nominal_adaptive_parameters(n, m, point.rd2.C.shape[0])
        curves["snapshot t=0 (seed uncertainty, tau 1.5 s)"] = snapshot_margins(
            point.rd2, np.array(SEED_THETA_P_T), np.array(SEED_LAMBDA), np.array([1.5, 1.5]), psi_lambda, psi_m)
    if args.plot:
        plot_margins(curves, args.plot, f"VFA loop at the plant input, eta = {point.eta_deg:g} deg")
    result = {"eta_deg": point.eta_deg, "epsilon": point.rd2.epsilon,
              "loops": {name: c.summary() for name, c in curves.items()}}
    if args.json:
        json.dump(result, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        for name, c in curves.items():
            s = c.summary()
            gm = ["-inf" if v is None else f"{v:.1f}" for v in s["gain_margin_db"]]
            stable = "stable" if s["closed_loop_stable"] else f"UNSTABLE (max Re {s['closed_loop_max_real']:.3g})"
            print(f"eta = {point.eta_deg:g} deg, {name}: closed loop {stable}; alpha = {c.alpha:.3f} at "
                  f"{c.alpha_frequency:.3g} rad/s, beta = {c.beta:.3f} at {c.beta_frequency:.3g} rad/s; "
                  f"GM [{gm[0]}, {gm[1]}] dB, PM +-{s['phase_margin_deg']:.1f} deg")
        if args.plot:
            print(f"wrote {args.plot}")
    return EXIT_OK


# ---------------------------------------------------------------- uncertainty

def _add_uncertainty_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--eta", type=float, required=True, help="trim dihedral, deg")
    parser.add_argument("--eta-dot", type=float, required=True, help="off-equilibrium dihedral rate, deg/s")
    parser.add_argument("--json", action="store_true", help="print the fit as JSON")
    parser.add_argument("--speed", type=float, default=68.0, dest="speed_ft_s", help="trim airspeed, ft/s")
    parser.add_argument("--altitude", type=float, default=40_000.0, dest="altitude_ft", help="trim altitude, ft")
    parser.add_argument("--alpha", type=float, default=2.8, dest="alpha_deg", help="trim alpha, deg")
    parser.add_argument("--airframe", help="airframe TOML overriding the default")


def _run_uncertainty(args: argparse.Namespace) -> int:
    import numpy as np

    from fsw.design.uncertainty import characterize

    fit = characterize(args.eta, args.eta_dot, args.speed_ft_s, args.altitude_ft, args.alpha_deg, _airframe(args))
    if args.json:
        json.dump(fit.to_json(), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return EXIT_OK
    with np.printoptions(precision=5, suppress=False, linewidth=120):
        print(f"eta = {fit.eta_deg:g} deg, eta_dot0 = {fit.eta_dot_deg_s:g} deg/s "
              f"(max |X_dot| there {fit.off_equilibrium_max_state_rate:.3g})")
        print("Theta^T (rows d_ao, d_ec; columns V, alpha, theta, q, eta, eta_dot):")
        print(fit.theta_t)
        print("Lambda (rows/columns d_ao, d_ec):")
        print(fit.lambda_fit)
    print(f"residual ||A - A_p - B_p Theta^T|| = {100 * fit.residual_a_relative:.3f} % of ||A_p|| "
          f"(change fitted: {100 * fit.change_a_relative:.3f} %)")
    print(f"residual ||B - B_p Lambda|| = {100 * fit.residual_b_relative:.3f} % of ||B_p|| "
          f"(change fitted: {100 * fit.change_b_relative:.3f} %)")
    return EXIT_OK


# ---------------------------------------------------------------- calibrate-uncertainty

def _add_calibrate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gain-margin-db", type=float, nargs=2, metavar=("LOW", "HIGH"), default=[-4.0, 4.6],
                        help="targeted t = 0 snapshot gain margin, dB (default the seed's -4.0 4.6)")
    parser.add_argument("--phase-margin-deg", type=float, default=23.8,
                        help="targeted t = 0 snapshot phase margin, deg (default the seed's 23.8)")
    parser.add_argument("--tau", type=float, default=1.5, help="true actuator time constant, s (default 1.5)")
    parser.add_argument("--actuator-model", choices=("seed", "unity-dc"), default="seed",
                        help="actuator truth: the seed's eq. (9) (default) or tau u_p' = -u_p + u")
    parser.add_argument("--eta", type=float, default=10.0, help="trim dihedral, deg; the nearest table point "
                                                                "is used (default 10)")
    parser.add_argument("--table", help="take the design point from this gain table (default: design at --eta)")
    parser.add_argument("--scale-max", type=float, default=1.0,
                        help="first scan over [0, SCALE_MAX] (doubled while no match, up to 64x; default 1)")
    parser.add_argument("--json", action="store_true", help="print the result (with the scan) as JSON")
    _add_design_options(parser)


def _calibrate_usage_error(args: argparse.Namespace) -> str | None:
    import math

    low, high = args.gain_margin_db
    if not (math.isfinite(low) and math.isfinite(high) and low < 0 < high):
        return f"--gain-margin-db needs LOW < 0 < HIGH, got {low:g} {high:g}"
    if not (math.isfinite(args.phase_margin_deg) and 0 < args.phase_margin_deg < 180):
        return f"--phase-margin-deg must be in (0, 180), got {args.phase_margin_deg:g}"
    if not (math.isfinite(args.tau) and args.tau > 0):
        return f"--tau must be > 0, got {args.tau:g}"
    if not math.isfinite(args.eta):
        return f"--eta must be finite, got {args.eta:g}"
    if not (math.isfinite(args.scale_max) and 0 < args.scale_max <= 64):
        return f"--scale-max must be in (0, 64], got {args.scale_max:g}"
    return None


def _margins_line(s) -> str:
    import math

    lo, hi = (f"{v:.2f}" if math.isfinite(v) else f"{v}" for v in s.gain_margin_db)
    stable = "stable" if s.closed_loop_stable else f"UNSTABLE (max Re {s.closed_loop_max_real:.3g})"
    return (f"scale {s.scale:.4f}: GM [{lo}, {hi}] dB, PM +-{s.phase_margin_deg:.2f} deg, alpha {s.alpha:.3f}, "
            f"beta {s.beta:.3f}, closed loop {stable}")


def _run_calibrate(args: argparse.Namespace) -> int:
    from fsw.design.calibration import MarginTargets, calibrate_uncertainty_scale
    from fsw.design.gain_table import build_gain_table
    from fsw.gain_table import load_gain_table

    problem = _calibrate_usage_error(args)
    if problem:
        print(f"vfa-fsw calibrate-uncertainty: {problem}", file=sys.stderr)
        return EXIT_USAGE
    if args.table:
        points = load_gain_table(args.table).points
    else:
        params = _design_params(args, eta_min_deg=args.eta, eta_max_deg=args.eta, eta_step_deg=1.0)
        points = build_gain_table(params, _airframe(args)).points
    targets = MarginTargets(args.gain_margin_db[0], args.gain_margin_db[1], args.phase_margin_deg)
    result = calibrate_uncertainty_scale(points, args.eta, tau_true_s=args.tau, actuator_model=args.actuator_model,
                                         targets=targets, scale_max=args.scale_max)
    if args.json:
        json.dump(result.to_json(), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return EXIT_OK
    print(f"eta = {result.eta_deg:g} deg, tau = {result.tau_true_s:g} s, actuator model {result.actuator_model}; "
          f"Theta = scale x seed Theta_p*, Lambda* = seed; targets GM [{targets.gain_margin_low_db:g}, "
          f"{targets.gain_margin_high_db:g}] dB, PM +-{targets.phase_margin_deg:g} deg")
    print(f"  at scale 0:          {_margins_line(result.at_zero)}")
    if result.phase_match is not None:
        label = "stability boundary" if result.phase_match_at_stability_boundary else "phase match"
        print(f"  {label + ':':<20} {_margins_line(result.phase_match)}")
    else:
        print("  phase match:         none")
    if result.least_mismatch is not None:
        print(f"  least mismatch:      {_margins_line(result.least_mismatch)} "
              f"(RMS relative error {result.least_mismatch.mismatch:.3f})")
    else:
        print("  least mismatch:      none")
    unstable = result.first_unstable_scale
    print(f"  scan: {len(result.scan)} scales on [0, {result.scale_searched_max:g}], margins "
          f"{'monotone' if result.monotonic else 'NOT monotone'} in the scale, first unstable scale "
          f"{'none' if unstable is None else f'{unstable:.4g}'}")
    for note in result.notes:
        print(f"  note: {note}")
    print(f"  matched: {'yes' if result.matched else 'NO'}")
    return EXIT_OK


# ---------------------------------------------------------------- fig1-scale

def _add_fig1_scale_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--taus", type=float, nargs="+", default=[1.5, 4.0], metavar="S",
                        help="true actuator time constants, s (default the seed's 1.5 4)")
    parser.add_argument("--factor", type=float, default=1.1,
                        help="the scale is FACTOR x the last stability boundary (default 1.1)")
    parser.add_argument("--grid", type=float, default=0.05, help="rounded to the nearest GRID (default 0.05)")
    parser.add_argument("--eta", type=float, default=10.0, help="trim dihedral, deg; the nearest table point "
                                                                "is used (default 10)")
    parser.add_argument("--table", help="take the design point from this gain table (default: design at --eta)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    _add_design_options(parser)


def _run_fig1_scale(args: argparse.Namespace) -> int:
    import math

    from fsw.design.errors import DesignCheckError
    from fsw.design.fig1_scale import fig1_scale
    from fsw.design.gain_table import build_gain_table
    from fsw.gain_table import GainTableError, load_gain_table

    bad = [f"--taus {t:g}" for t in args.taus if not (math.isfinite(t) and t > 0)]
    if not math.isfinite(args.eta):
        bad.append(f"--eta {args.eta:g}")
    if bad:
        print(f"vfa-fsw fig1-scale: must be finite and > 0: {', '.join(bad)}", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.table:
            points = load_gain_table(args.table).points
        else:
            params = _design_params(args, eta_min_deg=args.eta, eta_max_deg=args.eta, eta_step_deg=1.0)
            points = build_gain_table(params, _airframe(args)).points
        result = fig1_scale(points, args.eta, args.taus, args.factor, args.grid)
    except (DesignCheckError, GainTableError) as error:
        print(f"vfa-fsw fig1-scale: {error}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        json.dump(result.to_json(), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return EXIT_OK
    print(f"eta = {result.eta_deg:g} deg; t = 0 snapshot loop (baseline, seed actuator form, Theta = scale x seed "
          "Theta_p*, Lambda* = seed)")
    for tau, bound, real in zip(result.taus_s, result.boundaries, result.max_real_at_scale, strict=True):
        print(f"  tau {tau:g} s: loses stability at scale {bound:.4f}; at the chosen scale max Re {real:+.4f} 1/s "
              f"(doubling time {math.log(2) / real:.0f} s)")
    print(f"  scale = round({result.factor:g} x {result.boundary_all_taus:.4f}, {result.grid:g}) = {result.scale:g}")
    return EXIT_OK


SUBCOMMANDS: list[Subcommand] = [
    Subcommand("design", "build the gain table (every point SPR-certified)", _add_design_arguments, _run_design),
    Subcommand("margins", "baseline singular-value margins at the plant input", _add_margins_arguments,
               _run_margins),
    Subcommand("uncertainty", "fit Theta, Lambda at an off-equilibrium point", _add_uncertainty_arguments,
               _run_uncertainty),
    Subcommand("calibrate-uncertainty", "scale of the seed's Theta_p* matching the seed's t = 0 snapshot margins",
               _add_calibrate_arguments, _run_calibrate),
    Subcommand("fig1-scale", "uncertainty scale of the paper's Fig. 1 scenario: beyond the t = 0 loop's stability "
               "boundary at every tau", _add_fig1_scale_arguments, _run_fig1_scale),
    Subcommand("run", process.RUN_HELP, process.add_run_arguments, process.run_command),  # fsw/process.py
    Subcommand("replay", replay.REPLAY_HELP, replay.add_replay_arguments, replay.replay_command),  # fsw/replay.py
]


def build_parser(subcommands: list[Subcommand] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vfa-fsw", description="VFA flight software: offline design tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in subcommands or SUBCOMMANDS:
        sub_parser = sub.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(sub_parser)
        sub_parser.set_defaults(handler=command.handler)
    return parser


def main(argv: list[str] | None = None) -> int:
    from fsw.design.errors import DesignCheckError
    from fsw.gain_table import GainTableError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits on --help (0) and on usage errors (2)
        return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
    if getattr(args, "handler", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return args.handler(args)
    except (DesignCheckError, GainTableError) as exc:
        print(f"vfa-fsw {args.command}: {exc}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    except ValueError as exc:  # trim, parameter and airframe errors of the simulator name their field
        print(f"vfa-fsw {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    except OSError as exc:   # a path: a directory given as a file, an unwritable output
        from proto.exit_codes import path_error

        print(f"vfa-fsw {args.command}: error: {path_error(exc)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
