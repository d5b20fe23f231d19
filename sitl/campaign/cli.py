"""`vfa-sitl campaign`, `campaign-report` and `campaign-certs` (project issue 12; sitl/campaign/runner.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from proto.exit_codes import EXIT_FAILED, EXIT_OK
from sitl.analysis.metrics import json_safe

INSECURE_WARNING = ("warning: --insecure: the Dask cluster's links are plain TCP without authentication; anyone who "
                    "reaches the scheduler can run code on its workers (docs/campaigns.md)")


def _axes(text: str | None) -> tuple[str, str] | None:
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise ValueError(f"--axes must be two grid axes separated by a comma, got {text!r}")
    return parts[0], parts[1]


def _tls(args) -> tuple[str, str, str] | None:
    given = [args.tls_ca_file, args.tls_cert, args.tls_key]
    if not any(given):
        return None
    if not all(given):
        raise ValueError("--tls-ca-file, --tls-cert and --tls-key go together")
    for flag, path in zip(("--tls-ca-file", "--tls-cert", "--tls-key"), given, strict=True):
        if not Path(path).is_file():
            raise ValueError(f"{flag} {path}: no such file")
    return args.tls_ca_file, args.tls_cert, args.tls_key


def cmd_campaign(args) -> int:
    from sitl.campaign.runner import run_campaign
    from sitl.campaign.spec import load_campaign
    from sitl.run.gain_files import resolve_gain_table

    campaign = load_campaign(args.file)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise ValueError("--workers sizes the embedded cluster; with --scheduler the cluster's own workers run")
    axes = _axes(args.axes)
    if axes is not None:
        for axis in axes:
            if axis not in campaign.grid or axis == "controller":
                raise ValueError(f"--axes {args.axes}: {axis!r} is not a grid axis of the campaign other than "
                                 f"controller (grid: {list(campaign.grid)})")
    tls = _tls(args)
    if args.insecure:
        print(f"vfa-sitl campaign: {INSECURE_WARNING}", file=sys.stderr)
    out_dir = Path(args.out)
    gains_path, _ = resolve_gain_table(args.gains, None, args.json)
    summary = run_campaign(campaign, out_dir, Path(gains_path).read_text(), workers=args.workers,
                           scheduler=args.scheduler, progress=not args.json and sys.stderr.isatty(),
                           insecure=args.insecure, tls=tls, axes=axes)
    if args.json:
        print(json.dumps(json_safe(summary), allow_nan=False))
    else:
        where = (f"{summary['workers']} workers on {summary['scheduler']}" if summary["scheduler"]
                 else "nothing left to run, no cluster started")
        print(f"campaign {summary['campaign']}: {summary['runs']} runs, {summary['completed']} completed now, "
              f"{summary['skipped']} already done, {summary['failed']} failed; ok {summary['ok']}, diverged "
              f"{summary['diverged']}, error {summary['error']}; {where}; {summary['wall_time_s']:.1f} s")
        print(f"results: {summary['results']}; plots: {', '.join(summary['plots'])}")
    return EXIT_OK if summary["error"] == 0 else EXIT_FAILED


def cmd_campaign_report(args) -> int:
    from sitl.campaign.report import write_report
    from sitl.campaign.runner import read_results

    out_dir = Path(args.dir)
    summary_path = out_dir / "campaign.json"
    if not (out_dir / "results.parquet").is_file() or not summary_path.is_file():
        raise ValueError(f"{out_dir} has no results.parquet and campaign.json (run vfa-sitl campaign first)")
    summary = json.loads(summary_path.read_text())
    rows = read_results(out_dir / "results.parquet")
    plots = write_report(out_dir, rows, summary["grid"], summary["campaign"], _axes(args.axes))
    print(json.dumps({"plots": plots}) if args.json else "\n".join(plots))
    return EXIT_OK


def cmd_sweep_report(args) -> int:
    from sitl.analysis.sweep_report import write_sweep_report

    out_dir = Path(args.dir)
    if not (out_dir / "results.parquet").is_file():
        raise ValueError(f"{out_dir} has no results.parquet (run vfa-sitl campaign "
                         "scenarios/campaign-adaptation-sweep.toml first)")
    summary = write_sweep_report(out_dir)
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print((out_dir / "sweep.md").read_text())
        print(f"written: {out_dir / 'sweep.md'}, {out_dir / 'sweep.png'}, {out_dir / 'sweep.json'}")
    return EXIT_OK


def cmd_campaign_certs(args) -> int:
    """A self-signed certificate and key for a Dask cluster's TLS (scheduler, workers and client)."""
    from distributed.security import Security

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    out_dir.chmod(0o700)
    security = Security.temporary()
    files = {"ca.pem": security.tls_ca_file, "cert.pem": security.tls_client_cert, "key.pem": security.tls_client_key}
    for name, text in files.items():
        path = out_dir / name
        path.touch(mode=0o600)
        path.chmod(0o600)
        path.write_text(text)
    print("\n".join(str(out_dir / name) for name in files))
    return EXIT_OK


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="a campaign of runs on Dask (grid x Monte Carlo): results.parquet, plots")
    p.add_argument("file", help="campaign TOML file (scenarios/campaign-seed-envelope.toml)")
    p.add_argument("--out", required=True, help="directory for runs.jsonl, results.parquet, campaign.json, plots "
                   "(a rerun with the same DIR resumes)")
    p.add_argument("--workers", type=int, default=None, help="worker processes of the embedded LocalCluster "
                   "(default: the cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler, tls://HOST:PORT (tcp:// needs --insecure)")
    p.add_argument("--tls-ca-file", default=None, help="--scheduler: CA certificate (vfa-sitl campaign-certs)")
    p.add_argument("--tls-cert", default=None, help="--scheduler: client certificate")
    p.add_argument("--tls-key", default=None, help="--scheduler: client key")
    p.add_argument("--insecure", action="store_true", help="plain TCP, no TLS authentication (warns)")
    p.add_argument("--axes", default=None, help="the two grid axes of the envelope heatmap, e.g. "
                   "actuator_tau_s,uncertainty_scale (default: the two with most values)")
    p.add_argument("--gains", default=None, help="gain table (default: the cached default table)")
    p.add_argument("--json", action="store_true", help="print campaign.json (no progress bar)")
    p.set_defaults(func=cmd_campaign)
    p = sub.add_parser("campaign-report", help="redraw a campaign's plots from its results")
    p.add_argument("dir", help="the campaign's --out directory")
    p.add_argument("--axes", default=None, help="as for campaign")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_campaign_report)
    p = sub.add_parser("sweep-report", help="the adaptation sweep's table and heatmaps (sweep.md, sweep.png)")
    p.add_argument("dir", help="the sweep campaign's --out directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sweep_report)
    p = sub.add_parser("campaign-certs", help="a self-signed TLS certificate for a Dask cluster (ca/cert/key.pem)")
    p.add_argument("out", help="directory (created with mode 0700; files 0600)")
    p.set_defaults(func=cmd_campaign_certs)
