"""The baseline directory of a regression suite (project issue 27, items 1 and 4; docs/regression.md,
"Blessing a baseline").

Plain files a user commits::

    BASELINE/manifest.json                  what was blessed, on what, and why (below)
    BASELINE/flights/<run dir>/metrics.json    the run's metrics (sitl.regress.suite.CHECK_METRICS)
    BASELINE/flights/<run dir>/trajectory.parquet   its trajectory at TRAJECTORY_PERIOD_S (time_s + the signals)

``<run dir>`` is the run id with ``/`` replaced by ``__``. The manifest records the suite (name, file
hash), the gain table's content hash, the code version (``sitl.campaign.spec.code_version``), each run's
scenario hash and resume key, the platform (``platform_record``: CPU, the OpenBLAS variables, the numerics
fingerprint of ``sitl.analysis.numerics``, the library versions) and the history of blessings, each with its
reason and time. Only ``vfa-sitl regress --update --reason TEXT`` writes here; it writes every file of the
new baseline to a temporary directory beside it, then swaps it in, so a baseline is never half written.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import tempfile
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sitl.analysis.metrics import json_safe
from sitl.regress.suite import TRAJECTORY_SIGNALS, Suite

MANIFEST = "manifest.json"
#: The runs' files (not "runs/": a common ignore pattern, which would keep a committed baseline out of git).
FLIGHTS = "flights"
FORMAT = "vfa-regression-baseline/1"
TRAJECTORY_PERIOD_S = 0.1
LIBRARIES = ("numpy", "scipy", "numba", "llvmlite", "pymavlink", "eclipse-zenoh", "mcap", "protobuf", "pyarrow")


class BaselineError(ValueError):
    """A baseline directory that cannot be read; the message names the file and what is wrong."""


def platform_record() -> dict:
    """What floating point depends on here: CPU, BLAS settings, the numerics fingerprint, library versions."""
    from sitl.analysis.numerics import fingerprint

    cpu = ""   # /proc/cpuinfo's model name (platform.processor() would start uname)
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    numerics = fingerprint()
    return {"cpu": cpu, "machine": platform.machine(), "system": platform.system(),
            "python": sys.version.split()[0], "libraries": versions,
            "openblas": {k: v for k, v in os.environ.items() if k.startswith("OPENBLAS")},
            "numerics_digest": numerics.get("digest")}


def decimate(trace: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The samples of a run's trace nearest to every multiple of TRAJECTORY_PERIOD_S (the trace's own
    samples, no interpolation), time_s and the trajectory signals only."""
    t = np.asarray(trace["time_s"], dtype=float)
    if t.size == 0:
        return {"time_s": t, **{s: np.empty(0) for s in TRAJECTORY_SIGNALS}}
    ticks = np.round(t / TRAJECTORY_PERIOD_S)
    distance = np.abs(t - ticks * TRAJECTORY_PERIOD_S)
    order = np.lexsort((distance, ticks))            # by tick, nearest first
    first = np.concatenate(([True], ticks[order][1:] != ticks[order][:-1]))
    keep = np.sort(order[first])
    return {"time_s": t[keep], **{s: np.asarray(trace[s], dtype=float)[keep] for s in TRAJECTORY_SIGNALS}}


def write_trajectory(path: Path, trajectory: dict[str, np.ndarray]) -> None:
    table = pa.table({name: pa.array(np.asarray(trajectory[name], dtype=float), pa.float64())
                      for name in ("time_s", *TRAJECTORY_SIGNALS)})
    pq.write_table(table, path, compression="zstd")


def read_trajectory(path: Path) -> dict[str, np.ndarray]:
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as error:
        raise BaselineError(f"{path}: not a trajectory file: {error}") from None
    missing = [name for name in ("time_s", *TRAJECTORY_SIGNALS) if name not in table.column_names]
    if missing:
        raise BaselineError(f"{path}: the trajectory has no column {', '.join(missing)}")
    return {name: table.column(name).to_numpy() for name in ("time_s", *TRAJECTORY_SIGNALS)}


class Baseline:
    """A baseline directory as read (``exists`` False when there is none yet)."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.manifest: dict = {}
        path = directory / MANIFEST
        self.exists = path.exists()
        if self.exists:
            try:
                self.manifest = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
                raise BaselineError(f"{path}: not a baseline manifest: {error}") from None
            if self.manifest.get("format") != FORMAT:
                raise BaselineError(f"{path}: format {self.manifest.get('format')!r}, expected {FORMAT!r}")

    def run_entry(self, run_id: str) -> dict | None:
        return self.manifest.get("runs", {}).get(run_id)

    def metrics(self, run_id: str) -> dict | None:
        entry = self.run_entry(run_id)
        if entry is None:
            return None
        path = self.directory / FLIGHTS / entry["directory"] / "metrics.json"
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise BaselineError(f"{path}: cannot read the run's metrics: {error}") from None

    def trajectory(self, run_id: str) -> dict[str, np.ndarray] | None:
        entry = self.run_entry(run_id)
        if entry is None:
            return None
        return read_trajectory(self.directory / FLIGHTS / entry["directory"] / "trajectory.parquet")


def write_baseline(directory: Path, suite: Suite, results: dict[str, dict], gain_table_sha256: str,
                   code_version: str, reason: str, previous: Baseline | None, platform: dict | None = None) -> dict:
    """Bless ``results`` (run id -> {"metrics", "trajectory", "run"}) as the new baseline of ``suite``: every
    file written to a temporary directory, then swapped in. Returns the manifest."""
    now = datetime.now(UTC).isoformat(timespec="seconds")
    history = list(previous.manifest.get("history", []) if previous is not None and previous.exists else [])
    history.append({"time_utc": now, "reason": reason, "gain_table_sha256": gain_table_sha256,
                    "code_version": code_version, "suite_sha256": suite.sha256,
                    "runs": sorted(results)})
    manifest = {
        "format": FORMAT, "suite": suite.name, "suite_sha256": suite.sha256, "mode": suite.mode,
        "engine": suite.engine if suite.mode == "inprocess" else "processes",
        "gain_table_sha256": gain_table_sha256, "code_version": code_version,
        "blessed_utc": now, "reason": reason, "platform": platform or platform_record(),
        "trajectory_period_s": TRAJECTORY_PERIOD_S,
        "runs": {run_id: {"directory": suite.run(run_id).directory_name, "scenario": suite.run(run_id).scenario_file,
                          "scenario_sha256": suite.run(run_id).scenario_sha256, "key": suite.run(run_id).key}
                 for run_id in sorted(results)},
        "history": history,
    }
    directory.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{directory.name}-", dir=directory.parent))
    try:
        for run_id, result in results.items():
            run_dir = staging / FLIGHTS / suite.run(run_id).directory_name
            run_dir.mkdir(parents=True)
            (run_dir / "metrics.json").write_text(json.dumps(json_safe(result["metrics"]), indent=2, sort_keys=True)
                                                  + "\n", encoding="utf-8")
            write_trajectory(run_dir / "trajectory.parquet", result["trajectory"])
        (staging / MANIFEST).write_text(json.dumps(json_safe(manifest), indent=2, sort_keys=True) + "\n",
                                        encoding="utf-8")
        old = None
        if directory.exists():
            old = directory.with_name(f".{directory.name}-old-{os.getpid()}")
            os.replace(directory, old)
        os.replace(staging, directory)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return manifest
