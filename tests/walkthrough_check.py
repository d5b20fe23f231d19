"""The walk-through of docs/design.md ("Changing the service"), tried (project issue 26).

    python -m tests.walkthrough_check [--change NAME ...] [--json]

For each of the three changes a newcomer makes most (a command channel, a controller mode, a fault kind)
the repository is copied to a temporary directory (``tests.mutation_check.copy_repository``), the change
is made there with exactly the edits docs/design.md lists (a controller mode's generated protobuf module
is regenerated with ``python -m proto.generate``), and the generic tests that should pick the new entry up
run on the copy (``PYTHONPATH`` ahead of the editable install). The report names the files each change
touched (hand-edited and generated) and whether the tests passed. Exit 1 if a change touched more
hand-edited files than the doc says, or its tests failed; the change then needs more than the doc says.

Like the mutation check, this runs in minutes, not in CI. The first run found two things the registries
had missed: the compiled rd1 step adapted a non-adapting rd1 mode (it did not take the mode's ``adapts``),
and the ground-station tests listed the modes by hand.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tests.lanes import REPO
from tests.mutation_check import copy_repository


@dataclass(frozen=True)
class Edit:
    path: str
    original: str      # must occur exactly once
    replacement: str


@dataclass(frozen=True)
class Change:
    name: str
    what: str
    edits: tuple[Edit, ...]
    regenerate: bool           # python -m proto.generate after the edits
    max_files: int             # hand-edited files docs/design.md allows
    tests: tuple[str, ...]


CHANGES: tuple[Change, ...] = (
    Change("channel", "a ground-command channel: the surface rate limit (deg/s on the command, ControllerConfig)", (
        Edit("proto/channels.py", "                   minimum=5.0, maximum=30.0),\n)",
             "                   minimum=5.0, maximum=30.0),\n"
             "    CommandChannel(\"surface_rate_limit\", FIELD_VALUE, \"surface rate limit\",\n"
             "                   \"rate limit of the d_ao and d_ec commands\",\n"
             "                   scenario_key=\"surface_rate_limit_deg_s\", unit=\"deg/s\", wire_unit=\"rad/s\",\n"
             "                   wire_per_unit=DEG, minimum=5.0, maximum=200.0),\n)"),
        Edit("fsw/core.py", "            CHANNEL_SURFACE_LIMIT: self._set_surface_limit,\n",
             "            CHANNEL_SURFACE_LIMIT: self._set_surface_limit,\n"
             "            \"surface_rate_limit\": self._set_surface_rate_limit,\n"),
        Edit("fsw/core.py", "    def _event(self, severity: str, code: str, text: str, step_us: int) -> None:",
             "    def _set_surface_rate_limit(self, command: AcceptedCommand, step_us: int) -> None:\n"
             "        controller = self.controller\n"
             "        controller.config = replace(controller.config,\n"
             "                                    surface_rate_limit_rad_s=float(command.value)).validate()\n\n"
             "    def _event(self, severity: str, code: str, text: str, step_us: int) -> None:"),
    ), regenerate=False, max_files=2,
        tests=("tests/test_proto_channels.py", "tests/test_proto_scenario_toml.py", "tests/test_fsw_core.py",
               "tests/test_fsw_commands.py", "tests/test_ground_cli_errors.py")),
    Change("mode", "a controller mode: rd1_fixed, the rd1 law with its estimates held", (
        Edit("proto/controller_modes.py", ")\n\nCONTROLLER_MODES: tuple[str, ...] =",
             "    ControllerMode(\"rd1_fixed\", 4, 3, LAW_RD1, adapts=False, compiled=True,\n"
             "                   description=\"the rd1 law with its estimates held at nominal\"),\n"
             ")\n\nCONTROLLER_MODES: tuple[str, ...] ="),
        Edit("proto/vfa.proto", "  CONTROLLER_MODE_RD2 = 3;",
             "  CONTROLLER_MODE_RD2 = 3;\n"
             "  CONTROLLER_MODE_RD1_FIXED = 4;  // rd1 with adaptation off (\"rd1_fixed\")"),
    ), regenerate=True, max_files=2,
        tests=("tests/test_proto_controller_modes.py", "tests/test_proto_channels.py",
               "tests/test_proto_scenario_toml.py", "tests/test_fsw_gcs.py", "tests/test_proto.py")),
    Change("fault", "a fault kind with a field of its own: sensor_bias_step (a bias on the three sensors)", (
        Edit("proto/fault_kinds.py", "LINK_DROP = \"link_drop\"",
             "SENSOR_BIAS = FaultField(\"sensor_bias\", \"a bias added to what the sensors report\",\n"
             "                         ((\"q\", \"rad/s\"), (\"eta\", \"rad\"), (\"az\", \"ft/s^2\")),\n"
             "                         default=(0.0, 0.0, 0.0))\n"
             "SENSOR_BIAS_STEP = \"sensor_bias_step\"\nLINK_DROP = \"link_drop\""),
        Edit("proto/fault_kinds.py", ")\n\nFAULT_KINDS: tuple[str, ...] =",
             "    FaultKind(SENSOR_BIAS_STEP, TARGET_SENSORS, (SENSOR_BIAS,), compiled_stretch=False,\n"
             "              description=\"the sensors report with the fault's bias added\"),\n"
             ")\n\nFAULT_KINDS: tuple[str, ...] ="),
        Edit("proto/scenario.py",
             "    effectiveness: tuple[float, float] = (1.0, 1.0)   # actuator_degradation: multipliers [d_ao, d_ec]\n",
             "    effectiveness: tuple[float, float] = (1.0, 1.0)   # actuator_degradation: multipliers [d_ao, d_ec]\n"
             "    sensor_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)   # sensor_bias_step: [q, eta, A_z]\n"),
        Edit("simulator/faults.py", "from proto.fault_kinds import ACTUATOR_DEGRADATION,",
             "from proto.fault_kinds import SENSOR_BIAS_STEP, ACTUATOR_DEGRADATION,"),
        Edit("simulator/faults.py", "HANDLED_KINDS: tuple[str, ...] = (ACTUATOR_DEGRADATION,",
             "HANDLED_KINDS: tuple[str, ...] = (SENSOR_BIAS_STEP, ACTUATOR_DEGRADATION,"),
        Edit("simulator/faults.py", "        sensors_lost = any(fault.kind == LINK_DROP for fault in active)\n",
             "        for fault in active:\n"
             "            if fault.kind == SENSOR_BIAS_STEP:\n"
             "                measurement = tuple(m + b for m, b in zip(measurement, fault.sensor_bias, strict=True))\n"
             "        sensors_lost = any(fault.kind == LINK_DROP for fault in active)\n"),
    ), regenerate=False, max_files=3,
        tests=("tests/test_proto_fault_kinds.py", "tests/test_proto_scenario_toml.py")),
)


def apply(change: Change, root: Path) -> None:
    for edit in change.edits:
        path = root / edit.path
        text = path.read_text(encoding="utf-8")
        if text.count(edit.original) != 1:
            raise SystemExit(f"walkthrough_check: {change.name}: {edit.path}: the original text occurs "
                             f"{text.count(edit.original)} times, not once (the code moved: update the change)")
        path.write_text(text.replace(edit.original, edit.replacement), encoding="utf-8")


def changed_files(before: dict[str, bytes], root: Path) -> list[str]:
    return sorted(rel for rel, data in before.items() if (root / rel).read_bytes() != data)


def try_change(change: Change) -> dict:
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"vfa-walk-{change.name}-") as tmp:
        root = Path(tmp)
        copy_repository(REPO, root)
        before = {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*")
                  if p.is_file() and ".git" not in p.parts}
        apply(change, root)
        env = {**os.environ, "PYTHONPATH": str(root)}
        hand_edited = changed_files(before, root)
        if change.regenerate:
            subprocess.run([sys.executable, "-m", "proto.generate"], cwd=root, env=env, check=True,
                           capture_output=True)
        generated = [f for f in changed_files(before, root) if f not in hand_edited]
        result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *change.tests],
                                cwd=root, env=env, capture_output=True, text=True)
    tail = result.stdout.strip().splitlines()[-1] if result.stdout.strip() else result.stderr[-300:]
    return {"change": change.name, "what": change.what, "hand_edited": hand_edited, "generated": generated,
            "max_files": change.max_files, "tests": list(change.tests), "tests_passed": result.returncode == 0,
            "pytest": tail, "ok": result.returncode == 0 and len(hand_edited) <= change.max_files,
            "wall_s": round(time.monotonic() - started, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.walkthrough_check", description=__doc__.split("\n")[0])
    parser.add_argument("--change", action="append", choices=[c.name for c in CHANGES],
                        help="only this change (repeatable; default: all three)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    results = []
    for change in CHANGES:
        if args.change and change.name not in args.change:
            continue
        if not args.json:
            print(f"walkthrough_check: {change.name}: {change.what} ...", file=sys.stderr, flush=True)
        results.append(try_change(change))
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for r in results:
            print(f"{r['change']:8s} {'ok' if r['ok'] else 'FAILED'}: hand-edited {len(r['hand_edited'])} "
                  f"(at most {r['max_files']}): {', '.join(r['hand_edited'])}"
                  + (f"; generated: {', '.join(r['generated'])}" if r["generated"] else "")
                  + f"; tests: {r['pytest']} ({r['wall_s']} s)")
    return 0 if all(r["ok"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
