"""Campaigns on Dask (project issue 12): many runs of a scenario across cores and machines.

``vfa-sitl campaign FILE.toml --out DIR`` expands the campaign file (``sitl.campaign.spec``) into
runs and runs them as Dask tasks: on an embedded ``LocalCluster`` of N single-threaded worker
processes by default, or on a running Dask cluster (``--scheduler ADDRESS``). Each task is one
in-process run (``sitl.run.inprocess.run_inprocess``, compiled engine), or, in ``mode = "sitl"``, the
real SITL processes on the worker's host, in a session of their own (``sitl.run.launcher``).

Files in DIR:

- ``runs.jsonl``: the journal. One line per finished run, flushed and fsynced as it arrives, so a
  killed campaign loses at most the runs in flight. A rerun skips every run whose key is in it with
  status ``ok`` or ``diverged``; ``error`` runs are run again.
- ``results.parquet`` (pyarrow, ``RESULT_SCHEMA``): one row per run of the campaign, from the
  journal, rewritten atomically every few seconds and at the end.
- ``campaign.json``: the summary (also printed with ``--json``); the plots of ``sitl.campaign.report``.

A worker that dies mid-run has its run retried once (the scheduler's ``allowed-failures`` = 1 on
the embedded cluster; an external scheduler reports its own value in campaign.json), then the run
is marked ``error``. The embedded cluster's links are TLS with a temporary certificate (mutual
authentication: only this process's client and workers can join); ``--insecure`` uses plain TCP.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from fsw.gain_table import GainTable, validate_document
from sitl.analysis.metrics import METRICS, json_safe
from sitl.campaign.report import STATUSES, write_report
from sitl.campaign.report import finite as finite_or_none
from sitl.campaign.spec import Campaign, RunSpec, expand

#: The embedded cluster retries a run once after its worker died (dask ``allowed-failures``).
ALLOWED_FAILURES = 1
FLUSH_EVERY_S = 5.0

RESULT_SCHEMA = pa.schema([
    ("run_key", pa.string()), ("index", pa.int64()), ("cell", pa.int64()), ("draw", pa.int64()),
    ("campaign", pa.string()), ("mode", pa.string()), ("engine", pa.string()),
    ("controller", pa.string()), ("actuator_tau_s", pa.float64()), ("uncertainty_scale", pa.float64()),
    ("actuator_model", pa.string()), ("duration_s", pa.float64()),
    ("gamma_scale", pa.float64()), ("modification", pa.string()),   # the scenario's [adaptation] (issue 23)
    ("theta_p_relative_perturbation_rms", pa.float64()), ("sensor_noise_std", pa.list_(pa.float64())),
    ("noise_seed", pa.int64()), ("gust_amplitude_ft_s", pa.float64()), ("gust_start_s", pa.float64()),
    ("gust_duration_s", pa.float64()),
    ("status", pa.string()), ("message", pa.string()), ("diverged", pa.bool_()), ("diverged_at_s", pa.float64()),
    ("divergence_reason", pa.string()),
    *((name, pa.float64()) for name in METRICS),
    ("final_lambda_norm", pa.float64()), ("assumptions_hold", pa.bool_()), ("run_engine", pa.string()),
    ("sim_time_s", pa.float64()), ("wall_time_s", pa.float64()), ("worker", pa.string()),
    ("finished_at", pa.string()),
])


class CampaignRunError(RuntimeError):
    """The campaign cannot run (no cluster, a bad gain table); the message says why."""


# --- on the worker -----------------------------------------------------------------------------

_tables: dict[int, GainTable] = {}


def _table(gain_table_text: str) -> GainTable:
    """The gain table of a task, validated once per worker process."""
    key = hash(gain_table_text)
    if key not in _tables:
        _tables.clear()
        _tables[key] = validate_document(json.loads(gain_table_text), source="campaign gain table")
    return _tables[key]


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except ValueError:          # not on a Dask worker (called directly)
        return f"local:{os.getpid()}"


def _fly(run: RunSpec, gain_table_text: str) -> dict:
    if run.mode == "inprocess":
        from sitl.run.inprocess import run_inprocess

        return run_inprocess(run.scenario, list(_table(gain_table_text).points), engine=run.engine).summary
    from proto.scenario import scenario_to_toml
    from sitl.run.launcher import run_processes

    with tempfile.TemporaryDirectory(prefix=f"vfa-campaign-{run.key[:12]}-") as tmp:
        scenario_path = Path(tmp) / "scenario.toml"
        scenario_path.write_text(scenario_to_toml(run.scenario))
        gains_path = Path(tmp) / "gain-table.json"
        gains_path.write_text(gain_table_text)
        return run_processes(run.scenario, str(scenario_path), str(gains_path), None, None, Path(tmp) / "run")


def execute_run(run: RunSpec, gain_table_text: str, campaign_name: str) -> dict:
    """One run on a worker: its result row. An exception in the run is its result (status ``error``
    with the message); it is not retried, since the same configuration fails the same way."""
    started = time.perf_counter()
    row = {**run.parameter_row(), "campaign": campaign_name, "worker": _worker_address()}
    try:
        summary = _fly(run, gain_table_text)
    except Exception as error:  # noqa: BLE001 - a failed run is a result row, with its message
        row.update(status="error", message=f"{type(error).__name__}: {error}"[:2000])
    else:
        diverged = bool(summary["diverged"])
        row.update(status="diverged" if diverged else "ok", message=None, diverged=diverged,
                   diverged_at_s=finite_or_none(summary.get("diverged_at_s")),
                   divergence_reason=summary.get("divergence_reason"),
                   final_lambda_norm=finite_or_none(summary.get("final_lambda_norm")),
                   assumptions_hold=summary.get("assumptions", {}).get("holds"),
                   run_engine=summary.get("engine", "processes" if run.mode == "sitl" else None),
                   sim_time_s=finite_or_none(summary.get("sim_time_s")),
                   **{name: finite_or_none(summary.get(name)) for name in METRICS})
    row["wall_time_s"] = time.perf_counter() - started
    row["finished_at"] = datetime.now(UTC).isoformat(timespec="milliseconds")
    return row


def error_row(run: RunSpec, campaign_name: str, message: str, worker: str | None = None) -> dict:
    """The row of a run that did not return (its worker died, the task was lost)."""
    return {**run.parameter_row(), "campaign": campaign_name, "status": "error", "message": message[:2000],
            "worker": worker, "finished_at": datetime.now(UTC).isoformat(timespec="milliseconds")}


# --- the journal and the result file -----------------------------------------------------------

class Journal:
    """``runs.jsonl``: append-only, one JSON row per finished run, fsynced per row."""

    def __init__(self, path: Path):
        self.path = path
        self.unreadable_lines = 0

    def read(self) -> dict[str, dict]:
        """The last row of every run key in the journal. A torn last line (a kill mid-write) is skipped
        and counted in ``unreadable_lines``."""
        rows: dict[str, dict] = {}
        if not self.path.exists():
            return rows
        with self.path.open("rb") as handle:
            for line in handle:
                try:
                    row = json.loads(line)
                except (json.JSONDecodeError, UnicodeDecodeError):
                    self.unreadable_lines += 1
                    continue
                if isinstance(row, dict) and isinstance(row.get("run_key"), str) and row.get("status") in STATUSES:
                    rows[row["run_key"]] = row
                else:
                    self.unreadable_lines += 1
        return rows

    def append(self, row: dict) -> None:
        text = json.dumps(json_safe(row), allow_nan=False, separators=(",", ":"))
        with self.path.open("ab") as handle:
            if handle.tell() > 0:
                with self.path.open("rb") as tail:   # a torn line from a kill: start on a line of our own
                    tail.seek(-1, os.SEEK_END)
                    if tail.read(1) != b"\n":
                        handle.write(b"\n")
            handle.write(text.encode() + b"\n")
            handle.flush()
            os.fsync(handle.fileno())


def write_results(path: Path, rows: list[dict]) -> None:
    """``results.parquet``, atomically (a reader never sees half a file)."""
    columns = {name: [row.get(name) for row in rows] for name in RESULT_SCHEMA.names}
    table = pa.Table.from_pydict(columns, schema=RESULT_SCHEMA)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_results(path: Path) -> list[dict]:
    return pq.read_table(path).to_pylist()


# --- the cluster --------------------------------------------------------------------------------

@dataclass
class ClusterInfo:
    scheduler: str
    embedded: bool
    security: str
    allowed_failures: int | None


def _security(insecure: bool, tls: tuple[str, str, str] | None):
    from distributed.security import Security

    if tls is not None:
        ca, cert, key = tls
        return Security(require_encryption=True, tls_ca_file=ca, tls_client_cert=cert, tls_client_key=key)
    if insecure:
        return None
    return Security()       # from the dask configuration (distributed.comm.tls.*), if any


@contextlib.contextmanager
def open_client(workers: int | None, scheduler: str | None, insecure: bool = False,
                tls: tuple[str, str, str] | None = None) -> Iterator[tuple[object, ClusterInfo]]:
    """A Dask client: on a new ``LocalCluster`` of ``workers`` single-threaded processes (TLS with a
    temporary certificate unless ``insecure``), or on the scheduler at ``scheduler``."""
    import dask
    from distributed import Client, LocalCluster
    from distributed.security import Security

    if scheduler is None:
        n = workers or os.cpu_count() or 1
        security = None if insecure else Security.temporary()
        # The scheduler always serves HTTP (the dashboard address defaults to the well-known 8787):
        # here an ephemeral loopback port with the health route only, no dashboard, info or proxy pages.
        with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                              "distributed.scheduler.http.routes": ["distributed.http.health"]}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   scheduler_port=0, dashboard_address="127.0.0.1:0", security=security,
                                   silence_logs=40)
        try:
            client = Client(cluster, security=security)
            try:
                info = ClusterInfo(cluster.scheduler_address, True,
                                   "none (--insecure)" if insecure else "tls, temporary certificate",
                                   ALLOWED_FAILURES)
                yield client, info
            finally:
                client.close()
        finally:
            cluster.close()
        return
    check_scheduler_address(scheduler, insecure)
    try:
        client = Client(scheduler, security=_security(insecure, tls), timeout=30)
    except (OSError, TimeoutError) as error:
        raise CampaignRunError(f"--scheduler {scheduler}: cannot connect: {error}") from None
    try:
        try:
            allowed = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
        except Exception:  # noqa: BLE001 - only reported
            allowed = None
        security = "tls" if scheduler.startswith("tls://") else "none (--insecure)"
        yield client, ClusterInfo(scheduler, False, security, allowed)
    finally:
        client.close()


def check_scheduler_address(scheduler: str, insecure: bool) -> None:
    """A scheduler address is tls://HOST:PORT, or tcp://HOST:PORT with ``insecure``."""
    match = re.fullmatch(r"(tls|tcp)://([^\s/:]+|\[[0-9a-fA-F:]+\]):(\d{1,5})", scheduler)
    if match is None or not 0 < int(match.group(3)) < 65536:
        raise CampaignRunError(f"--scheduler must be tls://HOST:PORT (or tcp://HOST:PORT with --insecure), "
                               f"got {scheduler!r}")
    if match.group(1) == "tcp" and not insecure:
        raise CampaignRunError(f"--scheduler {scheduler}: a tcp:// scheduler is not authenticated (anyone who "
                               "reaches it can run code on its workers); use tls:// with --tls-ca-file, --tls-cert "
                               "and --tls-key (vfa-sitl campaign-certs), or pass --insecure")


def worker_addresses(client) -> list[str]:
    return sorted(client.scheduler_info(n_workers=-1)["workers"])


# --- the driver ---------------------------------------------------------------------------------

@dataclass
class Progress:
    done: int
    bar: object | None

    def advance(self, row: dict) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"{row['controller']} {row['status']}", refresh=False)


def run_campaign(campaign: Campaign, out_dir: Path, gain_table_text: str, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = False, insecure: bool = False,
                 tls: tuple[str, str, str] | None = None, axes: tuple[str, str] | None = None,
                 on_row: Callable[[dict, object], None] | None = None) -> dict:
    """Run what the journal in ``out_dir`` does not have yet; write results, plots and campaign.json.
    ``on_row(row, client)`` is called for each finished run (tests use it to kill a worker)."""
    started = time.perf_counter()
    if scheduler is not None:
        check_scheduler_address(scheduler, insecure)       # before anything is written
    try:
        table = validate_document(json.loads(gain_table_text), source="gain table")
    except ValueError as error:
        raise CampaignRunError(f"the gain table is not valid: {error}") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = expand(campaign, table.content_sha256)
    journal = Journal(out_dir / "runs.jsonl")
    have = {key: row for key, row in journal.read().items() if row["status"] in ("ok", "diverged")}
    pending = [run for run in runs if run.key not in have]
    skipped = len(runs) - len(pending)
    fresh: dict[str, dict] = {}
    results_path = out_dir / "results.parquet"
    info = None
    addresses: list[str] = []

    def all_rows() -> list[dict]:
        known = {**have, **fresh}
        return [known[run.key] for run in runs if run.key in known]

    if pending:
        if campaign.mode == "inprocess" and campaign.engine == "compiled" and scheduler is None:
            from sitl.run.jit import prepare_kernels

            prepare_kernels(campaign.scenario, list(table.points))   # the local workers load the on-disk cache
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(runs), initial=skipped, unit="run", file=sys.stderr, desc=campaign.name)
        tracker = Progress(skipped, bar)
        try:
            with open_client(workers, scheduler, insecure, tls) as (client, info):
                addresses = worker_addresses(client)
                if not addresses:
                    raise CampaignRunError(f"the scheduler {info.scheduler} has no workers")
                _run_pending(client, campaign, pending, gain_table_text, journal, fresh, tracker, on_row,
                             lambda: write_results(results_path, all_rows()))
        finally:
            if bar is not None:
                bar.close()
            if have or fresh or results_path.exists():     # no empty result file from a cluster that never ran
                write_results(results_path, all_rows())
    else:
        write_results(results_path, all_rows())
    rows = all_rows()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # empty cells in a partial campaign
        plots = write_report(out_dir, rows, {k: list(v) for k, v in campaign.grid.items()}, campaign.name, axes)
    wall = time.perf_counter() - started
    statuses = [row["status"] for row in rows]
    executed = len(fresh)
    summary = {
        "campaign": campaign.name, "campaign_file": str(campaign.path), "mode": campaign.mode,
        "runs": len(runs), "completed": sum(row["status"] != "error" for row in fresh.values()),
        "skipped": skipped, "failed": sum(row["status"] == "error" for row in fresh.values()),
        "ok": statuses.count("ok"), "diverged": statuses.count("diverged"), "error": statuses.count("error"),
        "engine": "dask", "run_engine": campaign.engine if campaign.mode == "inprocess" else "processes",
        "scheduler": info.scheduler if info else None, "embedded_cluster": info.embedded if info else None,
        "security": info.security if info else None, "allowed_failures": info.allowed_failures if info else None,
        "workers": len(addresses), "worker_addresses": addresses,
        "gain_table_sha256": table.content_sha256, "grid": {k: list(v) for k, v in campaign.grid.items()},
        "monte_carlo_runs": campaign.monte_carlo.runs if campaign.monte_carlo else None,
        "results": str(results_path), "journal": str(journal.path), "plots": plots,
        "journal_unreadable_lines": journal.unreadable_lines,
        "wall_time_s": wall, "runs_per_minute": executed / wall * 60.0 if executed else None,
        "run_wall_time_s_mean": (sum(row.get("wall_time_s") or 0.0 for row in fresh.values()) / executed
                                 if executed else None),
    }
    (out_dir / "campaign.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    return summary


def _run_pending(client, campaign: Campaign, pending: list[RunSpec], gain_table_text: str, journal: Journal,
                 fresh: dict[str, dict], tracker: Progress, on_row, flush: Callable[[], None]) -> None:
    from distributed import as_completed

    gains = client.scatter(gain_table_text, broadcast=True, hash=True)
    futures = {}
    for run in pending:
        future = client.submit(execute_run, run, gains, campaign.name, key=f"vfa-run-{run.key}", pure=False)
        futures[future] = run
    last_flush = time.monotonic()
    for future in as_completed(futures):
        run = futures[future]
        try:
            row = future.result()
        except Exception as error:  # noqa: BLE001 - KilledWorker (died twice), a lost task: an error row
            name = type(error).__name__
            reason = ("its worker died twice while running it" if name == "KilledWorker"
                      else "the task did not return")
            row = error_row(run, campaign.name, f"{reason} ({name}: {error})")
        fresh[run.key] = row
        journal.append(row)
        tracker.advance(row)
        if on_row is not None:
            on_row(row, client)
        if time.monotonic() - last_flush > FLUSH_EVERY_S:
            flush()
            last_flush = time.monotonic()
