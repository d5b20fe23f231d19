"""Campaigns on a real Dask engine (project issue 12): a LocalCluster of 2 workers, resume, an external
``dask scheduler`` and ``dask worker`` over TLS on loopback, a worker killed mid-campaign, and the SITL
mode. Every cluster is this test's own: ports chosen by the OS, certificates made for the test."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from sitl.campaign.runner import read_results, run_campaign
from sitl.campaign.spec import load_campaign

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "campaign-tiny.toml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_tiny_campaign_on_two_local_workers_then_resumed(tmp_path: Path, small_gain_table_path: Path) -> None:
    from sitl.campaign.spec import expand
    from sitl.run.inprocess import run_inprocess

    campaign = load_campaign(TINY)
    gains = small_gain_table_path.read_text()
    out = tmp_path / "tiny"
    first = run_campaign(campaign, out, gains, workers=2)
    assert (first["runs"], first["completed"], first["skipped"], first["failed"]) == (8, 8, 0, 0)
    assert first["engine"] == "dask" and first["workers"] == 2 and first["allowed_failures"] == 1
    assert first["scheduler"].startswith("tls://127.0.0.1:") and first["security"].startswith("tls")
    rows = read_results(out / "results.parquet")
    assert len(rows) == 8 and {r["status"] for r in rows} == {"ok"}
    assert {r["worker"] for r in rows} <= set(first["worker_addresses"])
    assert [r["index"] for r in rows] == list(range(8))
    for name in ("envelope.png", "distributions.png", "cells.md"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "campaign.json").read_text())["runs_per_minute"] > 0

    # a row is the run itself: the same numbers as flying its scenario here
    from fsw.gain_table import load_gain_table

    run = expand(campaign, load_gain_table(small_gain_table_path).content_sha256)[5]
    here = run_inprocess(run.scenario, list(load_gain_table(small_gain_table_path).points), engine="compiled")
    assert rows[5]["run_key"] == run.key and rows[5]["az_rms_error"] == here.summary["az_rms_error"]

    second = run_campaign(campaign, out, gains, workers=2)
    assert (second["completed"], second["skipped"], second["failed"]) == (0, 8, 0)
    assert second["workers"] == 0            # nothing to run: no cluster started
    assert read_results(out / "results.parquet") == rows

    from sitl.cli import main

    (out / "envelope.png").unlink()
    assert main(["campaign-report", str(out), "--axes", "uncertainty_scale,controller"]) != 0   # controller: refused
    assert main(["campaign-report", str(out)]) == 0 and (out / "envelope.png").stat().st_size > 0


def test_an_external_scheduler_and_worker_over_tls(tmp_path: Path, small_gain_table_path: Path) -> None:
    from distributed import Client
    from distributed.security import Security

    from sitl.cli import main

    certs = tmp_path / "certs"
    assert main(["campaign-certs", str(certs)]) == 0
    tls = [str(certs / "ca.pem"), str(certs / "cert.pem"), str(certs / "key.pem")]
    assert all(os.stat(p).st_mode & 0o077 == 0 for p in tls)
    tls_flags = ["--tls-ca-file", tls[0], "--tls-cert", tls[1], "--tls-key", tls[2]]
    port = _free_port()
    address = f"tls://127.0.0.1:{port}"
    logs = tmp_path / "logs"
    logs.mkdir()
    scheduler = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                                  str(port), "--protocol", "tls", "--no-dashboard", *tls_flags],
                                 stdout=subprocess.DEVNULL, stderr=(logs / "scheduler.log").open("w"))
    worker = subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "1", "--nthreads",
                               "1", "--host", "127.0.0.1", "--no-dashboard", "--name", "campaign-test-worker",
                               *tls_flags],
                              stdout=subprocess.DEVNULL, stderr=(logs / "worker.log").open("w"))
    try:
        security = Security(require_encryption=True, tls_ca_file=tls[0], tls_client_cert=tls[1],
                            tls_client_key=tls[2])
        deadline = time.monotonic() + 180
        worker_address = None
        with Client(address, security=security, timeout=60) as client:
            while time.monotonic() < deadline:
                workers = client.scheduler_info(n_workers=-1)["workers"]
                if workers:
                    (worker_address, info), = workers.items()
                    assert info["name"] == "campaign-test-worker"
                    break
                time.sleep(0.2)
        assert worker_address is not None, (logs / "worker.log").read_text()[-2000:]
        out = tmp_path / "external"
        env = dict(os.environ)
        cmd = [sys.executable, "-m", "sitl.cli", "campaign", str(TINY), "--out", str(out), "--scheduler", address,
               "--gains", str(small_gain_table_path), "--json", *tls_flags]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
        assert done.returncode == 0, done.stderr[-3000:]
        summary = json.loads(done.stdout)
        assert summary["scheduler"] == address and summary["embedded_cluster"] is False
        assert summary["worker_addresses"] == [worker_address] and summary["completed"] == 8
        rows = read_results(out / "results.parquet")
        assert len(rows) == 8 and {r["worker"] for r in rows} == {worker_address}
        # without TLS the client is refused: the scheduler takes only authenticated links
        refused = subprocess.run([*cmd[:7], "--insecure", "--scheduler", f"tcp://127.0.0.1:{port}"],
                                 capture_output=True, text=True, timeout=120, env=env)
        assert refused.returncode != 0
    finally:
        for process in (worker, scheduler):
            process.send_signal(signal.SIGINT)
        for process in (worker, scheduler):
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=10)


def test_a_tcp_scheduler_needs_insecure(tmp_path: Path, small_gain_table_path: Path) -> None:
    from sitl.cli import main

    code = main(["campaign", str(TINY), "--out", str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:9",
                 "--gains", str(small_gain_table_path), "--json"])
    assert code != 0 and not (tmp_path / "x" / "results.parquet").exists()


def test_a_worker_killed_mid_campaign_leaves_a_complete_result_file(tmp_path: Path,
                                                                    small_gain_table_path: Path) -> None:
    campaign = load_campaign(TINY)
    campaign = replace(campaign, scenario=replace(campaign.scenario, duration_s=40.0))   # runs long enough to hit
    killed: list[tuple[str, int]] = []
    in_flight: list[str] = []

    def kill_the_other_worker(row: dict, client) -> None:
        """Kill the other worker while it holds a run. It is stopped (SIGSTOP) first, so that it cannot
        finish a run between the scheduler's answer and the kill; if it holds none at this row (between
        two runs, say), it goes on and the next row tries again."""
        if killed:
            return
        pids = client.run(os.getpid)
        victim = next(address for address in sorted(pids) if address != row["worker"])
        os.kill(pids[victim], signal.SIGSTOP)
        time.sleep(0.2)   # a result the worker sent before it stopped reaches the scheduler
        holding = [str(key).removeprefix("vfa-run-") for key in client.processing([victim])[victim]]
        if not holding:
            os.kill(pids[victim], signal.SIGCONT)
            return
        in_flight.extend(holding)
        os.kill(pids[victim], signal.SIGKILL)
        killed.append((victim, pids[victim]))

    out = tmp_path / "killed"
    summary = run_campaign(campaign, out, small_gain_table_path.read_text(), workers=2, on_row=kill_the_other_worker)
    assert killed, "no worker was killed"
    rows = read_results(out / "results.parquet")
    assert len(rows) == summary["runs"] == 8 and len({r["run_key"] for r in rows}) == 8
    assert all(r["status"] in ("ok", "diverged") for r in rows), [r["message"] for r in rows]
    assert summary["failed"] == 0 and summary["completed"] == 8
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 8
    # the runs the dead worker had were retried and finished (allowed-failures = 1)
    assert in_flight, "the killed worker had no run assigned"
    by_key = {r["run_key"]: r for r in rows}
    retried = [(by_key[key]["status"], by_key[key]["worker"]) for key in in_flight]
    assert all(status in ("ok", "diverged") and worker != killed[0][0] for status, worker in retried), (killed, retried)


def test_sitl_mode_flies_the_real_processes_on_the_worker(tmp_path: Path, small_gain_table_path: Path) -> None:
    campaign = load_campaign(TINY)
    campaign = replace(campaign, mode="sitl", grid={"controller": ("rd2",)}, monte_carlo=None,
                       scenario=replace(campaign.scenario, duration_s=6.0))
    out = tmp_path / "sitl"
    summary = run_campaign(campaign, out, small_gain_table_path.read_text(), workers=1)
    rows = read_results(out / "results.parquet")
    assert len(rows) == 1 and rows[0]["status"] == "ok", rows[0]["message"]
    assert rows[0]["run_engine"] == "processes" and rows[0]["mode"] == "sitl"
    assert summary["run_engine"] == "processes" and rows[0]["sim_time_s"] >= 5.9
