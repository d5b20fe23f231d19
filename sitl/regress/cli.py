"""``vfa-sitl regress SUITE.toml [--baseline DIR] [--out DIR] [--workers N | --scheduler ADDR] [--update --reason
TEXT] [--junit FILE] [--json]`` (project issue 27, item 1; docs/regression.md).

Exit codes: 0 every check holds (with ``--update``: the baseline was blessed), 1 a regression (a check did not
hold, or a run did not fly), 2 a bad suite, a missing or unreadable baseline, a bad gain table or option; the
message names the run and the check, or the field and the value.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from sitl.analysis.metrics import json_safe

DEFAULT_BASELINE = "baseline"   # beside the suite file


def add_parser(subcommands) -> None:
    regress = subcommands.add_parser(
        "regress", help="fly a regression suite and check it against its blessed baseline (docs/regression.md)",
        description="Fly every run of SUITE.toml (the real processes in lockstep by default), check each metric "
                    "and trajectory against the suite's bounds and the baseline, write OUT/report.md (and a PNG "
                    "per failed run). Exit 0: every check holds; 1: a regression; 2: a bad suite or baseline.")
    regress.add_argument("suite", metavar="SUITE.toml", help="the suite file")
    regress.add_argument("--baseline", default=None, metavar="DIR",
                         help=f"the baseline directory (default: {DEFAULT_BASELINE}/ beside the suite file)")
    regress.add_argument("--out", default=None, metavar="DIR",
                         help="where runs, the journal and the report go (default: runs/regress-NAME-TIME); "
                              "a rerun into the same DIR resumes")
    where = regress.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="local Dask workers (default: one per CPU)")
    where.add_argument("--scheduler", default=None, metavar="ADDR",
                       help="an existing Dask scheduler, tls://HOST:PORT (tcp:// with --insecure)")
    regress.add_argument("--insecure", action="store_true",
                         help="plain TCP to the Dask cluster (warned); the embedded cluster is TLS otherwise")
    regress.add_argument("--tls-ca-file", default=None, metavar="PEM")
    regress.add_argument("--tls-cert", default=None, metavar="PEM")
    regress.add_argument("--tls-key", default=None, metavar="PEM")
    regress.add_argument("--gains", default=None, metavar="FILE",
                         help="gain table (default: the cached default table, built on a miss)")
    regress.add_argument("--update", action="store_true",
                         help="bless this run as the new baseline (needs --reason); without it the baseline is "
                              "never written")
    regress.add_argument("--reason", default=None, metavar="TEXT", help="why the baseline changes (--update)")
    regress.add_argument("--junit", default=None, metavar="FILE", help="write JUnit XML (one testcase per run and "
                                                                       "check)")
    regress.add_argument("--json", action="store_true", help="print the summary as JSON")
    regress.set_defaults(func=cmd_regress)


def _say(text: str) -> None:
    print(f"vfa-sitl regress: {text}", file=sys.stderr, flush=True)


def provenance_changes(manifest: dict, suite, gain_table_sha256: str, code: str, platform: dict) -> list[dict]:
    """What differs between the baseline's configuration and this run's, and what that means for a difference."""
    changes = []

    def note(what: str, before: object, after: object, meaning: str) -> None:
        if before != after:
            changes.append({"what": what, "baseline": before, "now": after, "meaning": meaning})

    note("gain table (sha256)", manifest.get("gain_table_sha256"), gain_table_sha256,
         "expected: another table flies other gains")
    note("code version (sha256 of proto, simulator, fsw, sitl)", manifest.get("code_version"), code,
         "the code changed: a difference is the change's (or a regression)")
    note("suite file (sha256)", manifest.get("suite_sha256"), suite.sha256, "the suite's checks or runs changed")
    for run in suite.runs:
        entry = manifest.get("runs", {}).get(run.run_id)
        if entry is not None:
            note(f"scenario of {run.run_id} (sha256)", entry.get("scenario_sha256"), run.scenario_sha256,
                 "expected: the scenario flies differently")
    base_platform = manifest.get("platform", {})
    note("platform numerics (sitl.analysis.numerics digest)", base_platform.get("numerics_digest"),
         platform.get("numerics_digest"), "floating point differs in the last bits: expect 'within the platform "
                                          "tolerance', not bit for bit")
    note("CPU", base_platform.get("cpu"), platform.get("cpu"), "another CPU: last-bit differences are possible")
    note("OpenBLAS settings", base_platform.get("openblas"), platform.get("openblas"),
         "another BLAS kernel: last-bit differences are possible")
    for name, version in (platform.get("libraries") or {}).items():
        note(f"{name} version", (base_platform.get("libraries") or {}).get(name), version,
             "another library version: last-bit differences are possible")
    return changes


def cmd_regress(args: argparse.Namespace) -> int:
    from sitl.campaign.runner import CampaignRunError
    from sitl.campaign.spec import code_version
    from sitl.regress.baseline import Baseline, BaselineError, platform_record, write_baseline
    from sitl.regress.compare import metric_verdicts, trajectory_verdicts
    from sitl.regress.report import kinds_seen, plot_run, write_json, write_junit, write_markdown
    from sitl.regress.runner import run_suite
    from sitl.regress.suite import SuiteError, load_suite
    from sitl.run.gain_files import resolve_gain_table

    started = time.perf_counter()
    platform = platform_record()   # before Dask starts: its workers' environment is not this process's
    try:
        suite = load_suite(args.suite)
    except SuiteError as error:
        _say(f"bad suite: {error}")
        return EXIT_USAGE
    if args.update and not (args.reason and args.reason.strip()):
        _say("--update needs --reason TEXT: the manifest records why the baseline changed")
        return EXIT_USAGE
    if args.reason is not None and not args.update:
        _say("--reason is only for --update (nothing is blessed without it)")
        return EXIT_USAGE
    if args.workers is not None and args.workers < 1:
        _say(f"--workers must be at least 1, got {args.workers}")
        return EXIT_USAGE
    tls_given = [v is not None for v in (args.tls_ca_file, args.tls_cert, args.tls_key)]
    if any(tls_given) and not all(tls_given):
        _say("--tls-ca-file, --tls-cert and --tls-key go together")
        return EXIT_USAGE
    baseline_dir = Path(args.baseline) if args.baseline else suite.path.parent / DEFAULT_BASELINE
    try:
        baseline = Baseline(baseline_dir)
    except BaselineError as error:
        _say(f"bad baseline: {error}")
        return EXIT_USAGE
    if not args.update:
        if not baseline.exists:
            _say(f"no baseline in {baseline_dir} (no manifest.json): bless one with --update --reason TEXT")
            return EXIT_USAGE
        missing = [run.run_id for run in suite.runs if baseline.run_entry(run.run_id) is None]
        if missing:
            _say(f"the baseline {baseline_dir} has no run {', '.join(missing)}: bless it with --update --reason TEXT")
            return EXIT_USAGE
    try:
        gains_path, table = resolve_gain_table(args.gains, None, quiet=args.json)
    except (OSError, ValueError) as error:
        _say(f"--gains: {error}")
        return EXIT_USAGE
    gain_text = Path(gains_path).read_text(encoding="utf-8")
    out_dir = Path(args.out) if args.out else Path("runs") / (
        f"regress-{suite.name}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}")
    if args.insecure:
        _say("WARNING: --insecure: the Dask links are plain TCP")
    tls = (args.tls_ca_file, args.tls_cert, args.tls_key) if all(tls_given) else None
    try:
        results = run_suite(suite, out_dir, gain_text, table.content_sha256, args.workers, args.scheduler,
                            args.insecure, tls, progress=not args.json)
    except CampaignRunError as error:
        _say(str(error))
        return EXIT_USAGE
    code = code_version()
    errors = {run_id: r["error"] for run_id, r in results.items() if "error" in r}
    verdicts = []
    for run in suite.runs:
        result = results[run.run_id]
        if "error" in result:
            continue
        in_baseline = baseline.exists and baseline.run_entry(run.run_id) is not None
        base_metrics = baseline.metrics(run.run_id) if in_baseline else None
        base_trajectory = baseline.trajectory(run.run_id) if in_baseline else None
        now_metrics = result["metrics"]
        # (--update with no baseline yet: the bounds only; with one, the comparison is reported, not required)
        verdicts += metric_verdicts(suite, run.run_id, now_metrics, base_metrics)
        if base_trajectory is not None:
            verdicts += trajectory_verdicts(suite, run.run_id, result["trajectory"], now_metrics.get("diverged_at_s"),
                                            base_trajectory,
                                            None if base_metrics is None else base_metrics.get("diverged_at_s"))
    changes = provenance_changes(baseline.manifest, suite, table.content_sha256, code, platform) \
        if baseline.exists else []
    failed = [v for v in verdicts if not v.passed]
    bound_failures = [v for v in failed if v.kind == ""]
    plots = {}
    for run_id in dict.fromkeys(v.run_id for v in failed):
        now = results[run_id]["trajectory"]
        path = out_dir / "plots" / f"{suite.run(run_id).directory_name}.png"
        plot_run(path, run_id, baseline.trajectory(run_id) if baseline.exists and baseline.run_entry(run_id)
                 else None, now, [v.check for v in failed if v.run_id == run_id][:4])
        plots[run_id] = str(path)
    blessed = None
    if args.update:
        if errors:
            _say(f"not blessed: {len(errors)} runs did not fly ({', '.join(errors)})")
        elif bound_failures:
            _say("not blessed: a bound does not hold (" + "; ".join(f"{v.run_id}: {v.check}"
                                                                   for v in bound_failures[:5]) + ")")
        else:
            manifest = write_baseline(baseline_dir, suite, results, table.content_sha256,
                                      code, args.reason.strip(), baseline, platform)
            blessed = {"directory": str(baseline_dir), "reason": manifest["reason"],
                       "runs": len(manifest["runs"])}
    if args.update:
        ok = blessed is not None
    else:
        ok = not failed and not errors
    summary = {
        "suite": suite.name, "suite_file": str(suite.path), "mode": suite.mode, "baseline": str(baseline_dir),
        "out": str(out_dir), "runs": len(suite.runs),
        "runs_resumed": sum(bool(r.get("resumed")) for r in results.values()),
        "runs_failed_to_fly": errors, "checks": len(verdicts), "checks_failed": len(failed),
        "failed": [v.as_dict() for v in failed], "comparisons": kinds_seen(verdicts),
        "configuration_changes": changes, "gain_table_sha256": table.content_sha256, "code_version": code,
        "platform": platform, "plots": plots, "blessed": blessed, "ok": ok,
        "wall_time_s": time.perf_counter() - started,
    }
    write_markdown(out_dir / "report.md", suite, verdicts, changes, errors, summary)
    write_json(out_dir / "report.json", summary, verdicts)
    if args.junit:
        write_junit(Path(args.junit), suite, verdicts, errors,
                    {run_id: float(r.get("wall_time_s") or 0.0) for run_id, r in results.items()})
    if args.json:
        print(json.dumps(json_safe(summary), indent=2, default=str))
    else:
        for v in failed[:20]:
            _say(f"FAIL {v.run_id}: {v.check}: {v.detail}")
        for run_id, message in errors.items():
            _say(f"FAIL {run_id}: the run did not fly: {message}")
        for change in changes:
            _say(f"configuration: {change['what']} differs from the baseline's ({change['meaning']})")
        counts = kinds_seen(verdicts)
        _say(f"{len(suite.runs)} runs, {len(verdicts)} checks, {len(failed)} failed; against the baseline: "
             f"{counts['identical']} bit for bit, {counts['platform']} within the platform tolerance, "
             f"{counts['changed']} changed; report {out_dir / 'report.md'} ({summary['wall_time_s']:.1f} s)")
        if blessed:
            _say(f"blessed {blessed['runs']} runs into {baseline_dir}: {blessed['reason']}")
    return EXIT_OK if ok else EXIT_FAILED
