"""Flying a regression suite on the campaign machinery (project issue 27, item 1): Dask, the embedded TLS
cluster or an existing scheduler (``sitl.campaign.runner.open_client``), resumable as a campaign is.

Each run is one Dask task (:func:`execute_run`): the real processes in lockstep in a session of their own
(``sitl.run.launcher.run_processes``; the trajectory read back from the run's MCAP) or an in-process run
(``sitl.run.inprocess.run_inprocess``). The task returns the run's metrics and its trajectory decimated to
``TRAJECTORY_PERIOD_S``. The driver writes both under ``OUT/runs/<run dir>/`` as they arrive, then journals
the run in ``OUT/runs.jsonl`` (fsynced): a rerun into the same ``OUT`` skips every run whose key is
journalled and whose files are there (the key covers the resolved scenario, the mode, the engine, the gain
table and the code version, ``sitl.campaign.spec.run_key``), and runs the rest.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from sitl.analysis.metrics import METRICS, json_safe
from sitl.campaign.report import finite as _finite
from sitl.campaign.runner import CampaignRunError, Journal, open_client, worker_addresses
from sitl.campaign.spec import code_version, run_key
from sitl.regress.baseline import decimate, read_trajectory, write_trajectory
from sitl.regress.suite import Suite, SuiteRun


def run_metrics(summary: dict, trace: dict[str, np.ndarray]) -> dict:
    """The metrics a suite checks (``sitl.regress.suite.CHECK_METRICS``) from a run's summary and trace."""
    diverged = bool(summary["diverged"])
    sim_time = float(summary.get("sim_time_s", trace["time_s"][-1]))
    lam = summary.get("final_lambda_norm", trace["lambda_norm"][-1] if "lambda_norm" in trace else None)
    return {**{name: _finite(summary.get(name)) for name in METRICS}, "diverged": diverged,
            "diverged_at_s": sim_time if diverged else None, "final_lambda_norm": _finite(lam),
            "sim_time_s": sim_time, "divergence_reason": summary.get("divergence_reason")}


def execute_run(run: SuiteRun, gain_table_text: str) -> dict:
    """One run on a worker: {"metrics", "trajectory" (lists), "wall_time_s", "engine"}; an exception in the run
    is returned as {"error": message}."""
    started = time.perf_counter()
    try:
        if run.mode == "inprocess":
            from fsw.gain_table import validate_document
            from sitl.run.inprocess import run_inprocess

            table = validate_document(json.loads(gain_table_text), source="suite gain table")
            result = run_inprocess(run.scenario, list(table.points), engine=run.engine)
            summary, trace = result.summary, result.trace
            engine = summary.get("engine")
        else:
            from proto.scenario import scenario_to_toml
            from sitl.run.launcher import read_run_log, run_processes

            with tempfile.TemporaryDirectory(prefix=f"vfa-regress-{run.key[:12]}-") as tmp:
                scenario_path = Path(tmp) / "scenario.toml"
                scenario_path.write_text(scenario_to_toml(run.scenario))
                gains_path = Path(tmp) / "gain-table.json"
                gains_path.write_text(gain_table_text)
                summary = run_processes(run.scenario, str(scenario_path), str(gains_path), None, None,
                                        Path(tmp) / "run")
                trace = read_run_log(Path(summary["log"]))
            engine = "processes"
    except Exception as error:  # noqa: BLE001 - a failed run is a result, with its message
        return {"error": f"{type(error).__name__}: {error}"[:2000], "wall_time_s": time.perf_counter() - started}
    trajectory = decimate(trace)
    return {"metrics": run_metrics(summary, trace), "engine": engine,
            "trajectory": {k: v.tolist() for k, v in trajectory.items()},
            "wall_time_s": time.perf_counter() - started}


def _keys(suite: Suite, gain_table_sha256: str) -> dict[str, str]:
    code = code_version()
    return {run.run_id: run_key(run.scenario, run.mode, run.engine, gain_table_sha256, code) for run in suite.runs}


def run_suite(suite: Suite, out_dir: Path, gain_table_text: str, gain_table_sha256: str, workers: int | None = None,
              scheduler: str | None = None, insecure: bool = False, tls: tuple[str, str, str] | None = None,
              progress: bool = False, on_result: Callable[[str, dict], None] | None = None) -> dict[str, dict]:
    """Fly what ``out_dir`` does not have yet; every run's result (run id -> {"metrics", "trajectory" (arrays),
    "engine", "resumed"} or {"error"}), in suite order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = _keys(suite, gain_table_sha256)
    journal = Journal(out_dir / "runs.jsonl")
    journalled = journal.read()
    results: dict[str, dict] = {}
    pending: list[SuiteRun] = []
    for run in suite.runs:
        key = keys[run.run_id]
        row = journalled.get(key)
        run_dir = out_dir / "runs" / run.directory_name
        if row is not None and row["status"] in ("ok", "diverged") and (run_dir / "trajectory.parquet").exists():
            metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
            results[run.run_id] = {"metrics": metrics, "trajectory": read_trajectory(run_dir / "trajectory.parquet"),
                                   "engine": row.get("run_engine"), "resumed": True}
        else:
            pending.append(replace(run, key=key))
    if pending:
        if progress:
            print(f"vfa-sitl regress: {suite.name}: {len(pending)} of {len(suite.runs)} runs to fly "
                  f"({len(suite.runs) - len(pending)} from {journal.path})", file=sys.stderr, flush=True)
        if suite.mode == "inprocess" and suite.engine == "compiled" and scheduler is None:
            from fsw.gain_table import validate_document
            from sitl.run.jit import prepare_kernels

            table = validate_document(json.loads(gain_table_text), source="gain table")
            prepare_kernels(pending[0].scenario, list(table.points))
        from distributed import as_completed

        with open_client(workers, scheduler, insecure, tls) as (client, info):
            if not worker_addresses(client):
                raise CampaignRunError(f"the scheduler {info.scheduler} has no workers")
            gains = client.scatter(gain_table_text, broadcast=True, hash=True)
            futures = {client.submit(execute_run, run, gains, key=f"vfa-regress-{run.key}", pure=False): run
                       for run in pending}
            done = len(suite.runs) - len(pending)
            for future in as_completed(futures):
                run = futures[future]
                try:
                    result = future.result()
                except Exception as error:  # noqa: BLE001 - a worker that died twice: the run's error
                    result = {"error": f"the task did not return ({type(error).__name__}: {error})"}
                done += 1
                if "error" in result:
                    results[run.run_id] = result
                    journal.append({"run_key": run.key, "run": run.run_id, "status": "error",
                                    "message": result["error"]})
                else:
                    trajectory = {k: np.asarray(v, dtype=float) for k, v in result["trajectory"].items()}
                    run_dir = out_dir / "runs" / run.directory_name
                    run_dir.mkdir(parents=True, exist_ok=True)
                    write_trajectory(run_dir / "trajectory.parquet", trajectory)
                    (run_dir / "metrics.json").write_text(json.dumps(json_safe(result["metrics"]), indent=2,
                                                                     sort_keys=True) + "\n", encoding="utf-8")
                    status = "diverged" if result["metrics"]["diverged"] else "ok"
                    journal.append({"run_key": run.key, "run": run.run_id, "status": status,
                                    "run_engine": result.get("engine"), "wall_time_s": result.get("wall_time_s")})
                    results[run.run_id] = {"metrics": result["metrics"], "trajectory": trajectory,
                                           "engine": result.get("engine"), "resumed": False,
                                           "wall_time_s": result.get("wall_time_s")}
                if progress:
                    state = "error" if "error" in result else ("diverged" if result["metrics"]["diverged"] else "ok")
                    print(f"vfa-sitl regress: [{done}/{len(suite.runs)}] {run.run_id}: {state} "
                          f"({result.get('wall_time_s', 0.0):.1f} s)", file=sys.stderr, flush=True)
                if on_result is not None:
                    on_result(run.run_id, result)
    return {run.run_id: results[run.run_id] for run in suite.runs}
