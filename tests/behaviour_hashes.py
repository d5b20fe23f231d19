"""Behaviour hashes: sha256 fingerprints of what the service computes, to show that a refactor kept
it bit for bit (issue 9). Not a test; run it on two commits and compare the JSON files:

    python -m tests.behaviour_hashes OUT_DIR [inprocess] [lockstep] [study] [--gains FILE]

- ``inprocess``: the in-process traces (every recorded column, float64 bytes) of five runs: seed-fig1
  rd2 (450 s), rd1 at tau 1.5 s (200 s), baseline (100 s), effectiveness-loss rd2 (200 s),
  multi-trim rd1 (150 s);
- ``lockstep``: seed-fig1 through the real processes; the serialized payloads of vfa/sim/truth,
  vfa/fsw/control and vfa/fsw/adaptation in the MCAP, in log order per topic;
- ``study``: ``study.json`` of ``vfa-sitl study`` without wall times, speed factors and paths.

Use one gain table for both commits (``--gains``; default: build it into OUT_DIR with
``vfa-fsw design``). Writes ``OUT_DIR/hashes-<parts>.json`` and prints each hash.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

RUNS = (("scenarios/seed-fig1.toml", "rd2", None, None),
        ("scenarios/seed-fig1.toml", "rd1", 1.5, 200.0),
        ("scenarios/seed-fig1.toml", "baseline", None, 100.0),
        ("scenarios/effectiveness-loss.toml", "rd2", None, 200.0),
        ("scenarios/multi-trim.toml", "rd1", None, 150.0))
LOGGED = ("vfa/sim/truth", "vfa/fsw/control", "vfa/fsw/adaptation")
UNSTABLE_KEYS = ("speed_factor", "gain_table", "plots", "setup_time_s")   # setup_time_s: wall time too


def _points(path: Path) -> list:
    try:   # a commit before issue 9 (tried first: an editable install can map the new module names)
        from fsw.control.gains import load_controller_points
    except ImportError:
        from fsw.gain_table import load_gain_table

        return list(load_gain_table(path).points)
    return load_controller_points(path)


def _trace_hash(trace: dict) -> str:
    digest = hashlib.sha256()
    for key in sorted(trace):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(trace[key], dtype=np.float64).tobytes())
    return digest.hexdigest()


def _stable(value):
    if isinstance(value, dict):
        return {k: _stable(v) for k, v in value.items() if "wall" not in k and k not in UNSTABLE_KEYS}
    if isinstance(value, list):
        return [_stable(v) for v in value]
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.behaviour_hashes", description=__doc__.split("\n\n")[0])
    parser.add_argument("out")
    parser.add_argument("parts", nargs="*", choices=("inprocess", "lockstep", "study"), default=None)
    parser.add_argument("--gains", default=None)
    args = parser.parse_args(argv)
    parts = args.parts or ["inprocess", "lockstep", "study"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gains = Path(args.gains) if args.gains else out / "gain-table.json"
    if not gains.exists():
        subprocess.run([sys.executable, "-m", "fsw.cli", "design", "--out", str(gains)], check=True)
    result: dict = {"gain_table_content_sha256": json.loads(gains.read_text())["provenance"]["content_sha256"]}
    if "inprocess" in parts:
        from proto.scenario import load_scenario
        from sitl.run.inprocess import run_inprocess

        points = _points(gains)
        for path, controller, tau, duration in RUNS:
            scenario = load_scenario(path)
            if duration is not None:
                scenario = dataclasses.replace(scenario, duration_s=duration)
            # the reference engine by name (the default became "compiled" in issue 26; before, it was "python")
            run = run_inprocess(scenario, points, controller=controller, actuator_tau_s=tau, engine="python")
            key = f"inprocess:{Path(path).stem}:{controller}:tau={tau}:duration={duration}"
            result[key] = {"trace": _trace_hash(run.trace), "steps": len(run.trace["time_s"]),
                           "az_rms_error": run.summary["az_rms_error"]}
            print(key, result[key], flush=True)
    if "lockstep" in parts:
        from mcap.reader import make_reader

        run_dir = out / "lockstep"
        done = subprocess.run([sys.executable, "-m", "sitl.cli", "run", "scenarios/seed-fig1.toml", "--gains",
                               str(gains), "--out", str(run_dir), "--json"], capture_output=True, text=True, check=True)
        summary = json.loads(done.stdout.strip().splitlines()[-1])
        digests: dict[str, hashlib._Hash] = {}
        counts: dict[str, int] = {}
        with sorted(run_dir.rglob("*.mcap"))[-1].open("rb") as log:
            for _schema, channel, message in make_reader(log).iter_messages():
                if channel.topic in LOGGED:
                    digests.setdefault(channel.topic, hashlib.sha256()).update(message.data)
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
        result["lockstep"] = {**{t: digests[t].hexdigest() for t in sorted(digests)},
                              **{f"{t}:messages": counts[t] for t in sorted(counts)},
                              "az_rms_error": summary.get("az_rms_error")}
        print("lockstep", result["lockstep"], flush=True)
    if "study" in parts:
        study_dir = out / "study"
        subprocess.run([sys.executable, "-m", "sitl.cli", "study", "--scenario", "scenarios/seed-fig1.toml",
                        "--gains", str(gains), "--out", str(study_dir)], check=True, capture_output=True)
        stable = _stable(json.loads((study_dir / "study.json").read_text()))
        result["study"] = hashlib.sha256(json.dumps(stable, sort_keys=True, default=str).encode()).hexdigest()
        print("study", result["study"], flush=True)
    (out / f"hashes-{'-'.join(parts)}.json").write_text(json.dumps(result, indent=1, sort_keys=True, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
