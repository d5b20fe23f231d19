"""Campaign throughput on Dask (project issue 12): ``vfa-sitl bench --campaign [--json]``.

In one run, on this machine:

- the same campaign (the seed study, 450 s, baseline and rd2 compiled, ``--runs`` draws per cell) on an
  embedded LocalCluster of 1 worker, then of 2 (or ``--workers``): wall time, runs per minute, the mean
  run's own wall time (on its worker), and the cluster's start-up;
- the scheduler's cost per task: ``--tasks`` no-op tasks through the same kind of cluster, submitted
  and gathered as the campaign does (``as_completed``);
- the result size: bytes of one row as Dask moves it (pickled) and per row of results.parquet;
- on paper, from those figures: the wall time of a 10,000-run campaign on 64 cores (``project``).

Rd1 (not compiled) is left out: it runs in Python at about a twentieth of the others' speed, and
would measure the Python loop, not the engine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from proto.scenario import load_scenario
from sitl.analysis.metrics import json_safe
from sitl.campaign.runner import open_client, read_results, run_campaign
from sitl.campaign.spec import Campaign, MonteCarlo

SEED = Path(__file__).resolve().parents[2] / "scenarios" / "seed-fig1.toml"


def bench_campaign(runs_per_cell: int, seed_path: Path) -> Campaign:
    scenario = load_scenario(seed_path)
    return Campaign(name="bench", path=seed_path, scenario=scenario, scenario_path=seed_path, mode="inprocess",
                    engine="compiled", grid={"controller": ("baseline", "rd2"), "uncertainty_scale": (0.1, 0.3)},
                    monte_carlo=MonteCarlo(runs=runs_per_cell, seed=11, theta_p_relative_std=0.2,
                                           sensor_noise_std=(0.0005, 0.0005, 0.01)))


def _noop(x: int) -> int:
    return x


def scheduler_overhead(tasks: int, workers: int) -> dict[str, float]:
    """Seconds per no-op task through a LocalCluster, submit to result, as the campaign drives it."""
    from distributed import as_completed

    with open_client(workers, None) as (client, _info):
        client.submit(_noop, -1, pure=False).result()         # connections up
        started = time.perf_counter()
        futures = [client.submit(_noop, i, pure=False) for i in range(tasks)]
        for future in as_completed(futures):
            future.result()
        wall = time.perf_counter() - started
    return {"tasks": tasks, "workers": workers, "wall_s": wall, "per_task_ms": wall / tasks * 1e3}


def measure(campaign: Campaign, gain_table_text: str, workers: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="vfa-bench-campaign-") as tmp:
        out = Path(tmp)
        started = time.perf_counter()
        summary = run_campaign(campaign, out, gain_table_text, workers=workers)
        wall = time.perf_counter() - started
        rows = read_results(out / "results.parquet")
        parquet_bytes = (out / "results.parquet").stat().st_size
    finished = [r for r in rows if r["status"] != "error"]
    return {"workers": workers, "runs": len(rows), "errors": len(rows) - len(finished), "wall_s": wall,
            "runs_per_minute": len(rows) / wall * 60.0,
            "run_wall_s_mean": sum(r["wall_time_s"] for r in finished) / max(1, len(finished)),
            "row_pickled_bytes": len(pickle.dumps(rows[0])) if rows else None,
            "parquet_bytes_per_row": parquet_bytes / max(1, len(rows)),
            "diverged": sum(r["status"] == "diverged" for r in rows), "summary_wall_s": summary["wall_time_s"]}


def project(run_s: float, per_task_s: float, startup_s: float, runs: int = 10_000, cores: int = 64) -> dict:
    """On paper: ``runs`` runs of ``run_s`` on ``cores`` single-threaded workers, one scheduler.
    The workers take runs / cores * run_s; the scheduler handles the tasks one after the other, so
    its share is runs * per_task_s unless it overlaps the work (it does while it is the smaller)."""
    compute = math.ceil(runs / cores) * run_s
    scheduler = runs * per_task_s
    return {"runs": runs, "cores": cores, "run_s": run_s, "compute_s": compute, "scheduler_s": scheduler,
            "startup_s": startup_s, "wall_s": startup_s + max(compute, scheduler),
            "limit": "compute" if compute >= scheduler else "scheduler"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vfa-sitl bench --campaign", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=6, help="Monte Carlo draws per cell (4 cells; default 6)")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    parser.add_argument("--tasks", type=int, default=2000, help="no-op tasks for the scheduler overhead")
    parser.add_argument("--gains", default=None)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from sitl.run.gain_files import resolve_gain_table

    counts = [int(w) for w in args.workers.split(",") if w.strip()]
    if not counts or min(counts) < 1 or args.runs < 1 or args.tasks < 1:
        parser.error("--runs, --tasks and every --workers count must be >= 1")
    gains_path, _ = resolve_gain_table(args.gains, None, True)
    text = Path(gains_path).read_text()
    campaign = bench_campaign(args.runs, SEED)
    started = time.perf_counter()
    with open_client(1, None):
        pass
    startup = time.perf_counter() - started
    results = []
    for workers in counts:
        print(f"bench --campaign: {campaign.n_runs} runs on {workers} worker(s) ...", file=sys.stderr, flush=True)
        results.append(measure(campaign, text, workers))
    overhead = scheduler_overhead(args.tasks, max(counts))
    per_run = results[0]["run_wall_s_mean"]
    out = {"campaign": {"scenario": str(SEED.name), "grid": {k: list(v) for k, v in campaign.grid.items()},
                        "runs_per_cell": args.runs, "runs": campaign.n_runs},
           "cpu_count": os.cpu_count(), "cluster_startup_s": startup, "by_workers": results,
           "scheduler": overhead, "speedup": {f"{r['workers']}": r["runs_per_minute"] / results[0]["runs_per_minute"]
                                              for r in results},
           "projection_10000_runs_64_cores": project(per_run, overhead["per_task_ms"] / 1e3, startup)}
    if args.json:
        print(json.dumps(json_safe(out), indent=2))
    else:
        print(f"campaign bench: {campaign.n_runs} runs of {SEED.name} (baseline, rd2; compiled), {os.cpu_count()} CPUs")
        print(f"  cluster start-up: {startup:.1f} s")
        for r in results:
            print(f"  {r['workers']} worker(s): {r['wall_s']:.1f} s, {r['runs_per_minute']:.1f} runs/min, mean run "
                  f"{r['run_wall_s_mean']:.2f} s on its worker, speed-up x{out['speedup'][str(r['workers'])]:.2f}")
        print(f"  scheduler: {overhead['per_task_ms']:.2f} ms per no-op task ({overhead['tasks']} tasks)")
        print(f"  result size: {results[0]['row_pickled_bytes']} B per row pickled, "
              f"{results[0]['parquet_bytes_per_row']:.0f} B per row in parquet")
        p = out["projection_10000_runs_64_cores"]
        print(f"  on paper, 10,000 runs on 64 cores: {p['wall_s'] / 60:.1f} min (compute {p['compute_s']:.0f} s, "
              f"scheduler {p['scheduler_s']:.0f} s, start-up {p['startup_s']:.0f} s; limited by {p['limit']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
