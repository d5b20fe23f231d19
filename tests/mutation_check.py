"""Does the suite bite? A mutation check (project issue 24, item 5).

    python -m tests.mutation_check [--mutant NAME ...] [--workers N] [--json] [--list]

Each mutant is one deliberate defect, a textual change to one line of the code (the original must
occur exactly once, so a refactor that moves it fails the check loudly instead of testing nothing). For
each mutant, one at a time, the repository's files (``git ls-files``: tracked and new, not ignored) are
copied to a temporary directory, the defect is applied there, and the tests that should catch it run
on the copy (``PYTHONPATH`` puts the copy ahead of the editable install, so the processes the SITL
tests start run the mutant too). A mutant is caught when at least one of those tests fails; the report
names them, with the lane each belongs to (``fast``: neither slow nor sitl; ``rest``: slow or sitl).
Exit 1 if any mutant survives, 2 on a bad mutant definition. Kernel mutants compile their own machine
code (a new source key, ``proto/cache_dirs.py``) into a temporary numba cache, about a minute each.

This runs in minutes, not in CI: CI proves the suite passes on the code, this proves it fails on
defects. The mutants and what caught each when last run are in the closing note of issue 24.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from tests.lanes import REPO


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str
    path: str              # repository-relative file
    original: str          # must occur exactly once in the file
    mutated: str
    tests: tuple[str, ...]  # the test files (or node ids) that should catch it
    kernel: bool = False    # a compiled-kernel source: a private numba cache


MUTANTS: tuple[Mutant, ...] = (
    Mutant("adaptive-law-sign-compiled", "the sign of the adaptive law (35) for Psi_Lambda, compiled kernel",
           "fsw/control/kernels.py",
           "new_lambda[i, j] = psi_lambda[i, j] - gamma_rows[i] * integral[i, j]",
           "new_lambda[i, j] = psi_lambda[i, j] + gamma_rows[i] * integral[i, j]",
           ("tests/test_sitl_kernels.py", "tests/test_sitl_seed_study.py"), kernel=True),
    Mutant("adaptive-law-sign-python", "the sign of the adaptive law (35) for Psi_Lambda, Python reference",
           "fsw/control/adaptive_period.py",
           "new_lambda = psi_lambda - gamma_rows[:, None] * integral",
           "new_lambda = psi_lambda + gamma_rows[:, None] * integral",
           ("tests/test_control_laws.py", "tests/test_fsw_fidelity.py", "tests/test_sitl_kernels.py")),
    Mutant("projection-removed-python", "the projection (clip to the Assumption 5-6 balls) removed, Python reference",
           "fsw/control/laws.py",
           "    norm2 = float(np.vdot(block, block))\n    if norm2 > bound * bound:",
           "    norm2 = float(np.vdot(block, block))\n    if False:",
           ("tests/test_control_laws.py", "tests/test_fsw_fidelity.py", "tests/test_sitl_kernels.py")),
    Mutant("projection-removed-compiled", "the projection (clip to the Assumption 5-6 balls) removed, compiled kernel",
           "fsw/control/kernels.py",
           "    norm2 = _fro2(block)\n    if norm2 > bound * bound:",
           "    norm2 = _fro2(block)\n    if False:",
           ("tests/test_sitl_kernels.py", "tests/test_control_laws.py"), kernel=True),
    Mutant("theta-p-rows-swapped", "the plant applies Theta_p*'s d_ao row to d_ec and back",
           "simulator/plant.py",
           "self._theta = tuple(tuple(unc.scale * v for v in row) for row in unc.theta_p_t)",
           "self._theta = tuple(tuple(unc.scale * v for v in row) for row in reversed(unc.theta_p_t))",
           ("tests/test_simulator_plant_model.py", "tests/test_sitl_kernels.py", "tests/test_sitl_seed_study.py")),
    Mutant("crm-gain-halved", "the gain table's rd2 CRM gain L halved",
           "fsw/design/gain_table.py",
           "K=frozen_array(st.baseline.k), L=frozen_array(design.l_gain), S=frozen_array(st.s),",
           "K=frozen_array(st.baseline.k), L=frozen_array(0.5 * design.l_gain), S=frozen_array(st.s),",
           ("tests/test_design_gain_table.py", "tests/test_design_margins.py", "tests/test_sitl_seed_study.py")),
    Mutant("lockstep-step-skipped", "the simulator does not advance the plant on one lockstep step (k = 200)",
           "simulator/serve.py",
           "            advanced = self._advance(pending.controls)",
           "            advanced = True if k == 200 else self._advance(pending.controls)",
           ("tests/test_sitl_lockstep.py", "tests/test_sitl_launcher.py")),
    Mutant("mavlink-signature-unchecked", "the MAVLink signature is not checked (any signature block passes)",
           "proto/mavlink_endpoint.py",
           "    if hashlib.sha256(signing_key + frame[:-6]).digest()[:6] != frame[-6:]:",
           "    if False:",
           ("tests/test_proto_link_hardening.py", "tests/test_proto_fuzz_mavlink.py", "tests/test_sitl_failures.py")),
    Mutant("zenoh-acl-widened", "the ground role may publish on the flight software's keys",
           "proto/zenoh_access.py",
           'AccessRole.GROUND: ("declarations-out", "send-fsw-queries",',
           'AccessRole.GROUND: ("declarations-out", "publish-fsw", "send-fsw-queries",',
           ("tests/test_proto_zenoh_session.py", "tests/test_sitl_security.py")),
    Mutant("log-message-dropped", "the logger silently drops the message of sequence number 100 on each channel",
           "ground/logger.py",
           "        channel_id = self._channel_id(key, message_type)\n        self._writer.add_message(",
           "        channel_id = self._channel_id(key, message_type)\n        if sequence != 100:\n"
           "            self._writer.add_message(",
           ("tests/test_ground_logger.py", "tests/test_sitl_launcher.py")),
    Mutant("az-sensor-sign", "the A_z sensor reports -A_z (ideal sensors)",
           "simulator/plant.py",
           "            return truth                                  # ideal sensors",
           "            return (truth[0], truth[1], -truth[2])",
           ("tests/test_simulator_plant_model.py", "tests/test_sitl_lockstep.py", "tests/test_sitl_kernels.py")),
    Mutant("surface-limit-removed-python", "no surface position limit, Python reference",
           "fsw/control/flight_controller.py",
           "        lim = self.config.surface_limit_rad\n        if lim is not None:",
           "        lim = self.config.surface_limit_rad\n        if False:",
           ("tests/test_control_flight_controller.py", "tests/test_sitl_kernels.py")),
    Mutant("surface-limit-removed-compiled", "no surface position limit, compiled kernel",
           "fsw/control/kernels.py",
           "    lim = config[C_SURFACE_LIMIT]\n    if not math.isnan(lim):",
           "    lim = config[C_SURFACE_LIMIT]\n    if False:",
           ("tests/test_sitl_kernels.py", "tests/test_control_flight_controller.py"), kernel=True),
    Mutant("regress-tolerance-ignored", "vfa-sitl regress: every metric within its tolerance of the baseline",
           "sitl/regress/compare.py",
           "    return abs(now - baseline) <= absolute + relative * abs(baseline)",
           "    return True",
           ("tests/test_sitl_regress.py",)),
    Mutant("replay-surfaces-not-compared", "vfa-fsw replay: the replayed surfaces never differ from the logged",
           "fsw/replay.py", "            if _bits(a) == _bits(b):\n                continue",
           "            if True:\n                continue", ("tests/test_fsw_replay.py",)),
)
BY_NAME = {mutant.name: mutant for mutant in MUTANTS}


class MutantError(ValueError):
    """A mutant that cannot be applied as defined."""


def repository_files(root: Path) -> list[str]:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=root, check=True,
                         capture_output=True).stdout.decode()
    return [name for name in out.split("\0") if name and (root / name).is_file()]


def copy_repository(root: Path, destination: Path) -> None:
    for name in repository_files(root):
        target = destination / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / name, target)


def apply(mutant: Mutant, root: Path) -> None:
    path = root / mutant.path
    text = path.read_text(encoding="utf-8")
    count = text.count(mutant.original)
    if count != 1:
        raise MutantError(f"mutant {mutant.name}: its original text occurs {count} times in {mutant.path} "
                          f"(must be exactly once): {mutant.original!r}")
    path.write_text(text.replace(mutant.original, mutant.mutated), encoding="utf-8")


def lane_of(markers: set[str]) -> str:
    return "rest" if markers & {"slow", "sitl"} else "fast"


def failed_tests(report: Path) -> list[str]:
    failed = []
    for case in ET.parse(report).getroot().iter("testcase"):
        if case.find("failure") is not None or case.find("error") is not None:
            failed.append(f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name', '')}")
    return failed


def markers_by_test(root: Path, env: dict[str, str], tests: tuple[str, ...]) -> dict[str, set[str]]:
    """Test id -> its marker names, from a collection on the unmutated repository."""
    code = ("import json, sys, pytest\n"
            "class P:\n"
            "    found = {}\n"
            "    def pytest_collection_finish(self, session):\n"
            "        for item in session.items:\n"
            "            P.found[item.nodeid] = sorted(m.name for m in item.iter_markers())\n"
            "pytest.main(['-q', '--co', '-p', 'no:cacheprovider', *sys.argv[1:]], plugins=[P()])\n"
            "print('MARKERS' + json.dumps(P.found))\n")
    out = subprocess.run([sys.executable, "-c", code, *tests], cwd=root, env=env, capture_output=True, text=True)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("MARKERS")), None)
    if line is None:
        raise MutantError(f"collecting {tests} failed: {out.stdout[-2000:]}{out.stderr[-2000:]}")
    return {nodeid: set(names) for nodeid, names in json.loads(line[len("MARKERS"):]).items()}


def run_mutant(mutant: Mutant, workers: str, jit_dir: Path) -> dict:
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"vfa-mutant-{mutant.name}-") as tmp:
        root = Path(tmp) / "repo"
        copy_repository(REPO, root)
        env = {**os.environ, "PYTHONPATH": str(root)}
        markers = markers_by_test(root, env, mutant.tests)
        apply(mutant, root)
        if mutant.kernel:
            env["VFA_JIT_CACHE_DIR"] = str(jit_dir)
        report = Path(tmp) / "report.xml"
        argv = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not compose",
                f"--junitxml={report}", *mutant.tests]
        if workers not in ("0", "1"):
            argv += ["-n", workers, "--dist", "loadfile"]
        print(f"mutant {mutant.name}: {mutant.what}\n  running {' '.join(mutant.tests)}", file=sys.stderr,
              flush=True)
        rc = subprocess.call(argv, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        caught = failed_tests(report) if report.exists() else []
    lanes = sorted({lane_of(markers.get(test, set())) for test in caught})
    result = {"mutant": mutant.name, "what": mutant.what, "file": mutant.path, "caught": bool(caught),
              "lanes": lanes, "catching_tests": caught, "tests_run": list(mutant.tests), "pytest_exit": rc,
              "elapsed_s": round(time.monotonic() - started, 1)}
    verdict = f"caught by {len(caught)} test(s), lane(s) {', '.join(lanes)}" if caught else "SURVIVED"
    print(f"  {verdict} in {result['elapsed_s']:.0f} s", file=sys.stderr, flush=True)
    return result


def format_table(results: list[dict]) -> str:
    lines = ["| mutant | lane | catching tests |", "|---|---|---|"]
    for r in results:
        names = [t.split("::", 1)[1] if "::" in t else t for t in r["catching_tests"]]
        shown = ", ".join(f"`{n}`" for n in names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
        lines.append(f"| {r['mutant']} ({r['what']}) | {', '.join(r['lanes']) or '-'} | "
                     f"{shown if names else '**none: survived**'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.mutation_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--mutant", action="append", choices=sorted(BY_NAME), help="only this mutant (repeatable)")
    parser.add_argument("--workers", default="2", help="pytest-xdist workers per mutant (default 2; 1: serial)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--list", action="store_true", help="print the mutants, run nothing")
    args = parser.parse_args(argv)
    mutants = [BY_NAME[name] for name in args.mutant] if args.mutant else list(MUTANTS)
    if args.list:
        for m in mutants:
            print(f"{m.name:32s} {m.path}: {m.what}")
        return 0
    for m in mutants:   # every definition applies to the code as it is, before anything runs
        try:
            if (REPO / m.path).read_text(encoding="utf-8").count(m.original) != 1:
                raise MutantError(f"mutant {m.name}: its original text does not occur exactly once in {m.path}")
        except (OSError, MutantError) as error:
            print(f"mutation_check: {error}", file=sys.stderr)
            return 2
    results = []
    with tempfile.TemporaryDirectory(prefix="vfa-mutant-jit-") as jit:
        for m in mutants:
            results.append(run_mutant(m, args.workers, Path(jit) / m.name))
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(format_table(results))
    survived = [r["mutant"] for r in results if not r["caught"]]
    if survived:
        print(f"mutation_check: {len(survived)} mutant(s) survived: {', '.join(survived)}", file=sys.stderr)
        return 1
    print(f"mutation_check: all {len(results)} mutants caught", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
