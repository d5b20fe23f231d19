"""The report of a regression run (project issue 27, item 1; docs/regression.md, "Reading the report"):
``OUT/report.md`` (what changed between the baseline and now, then a table: run, check, baseline, now,
verdict), ``OUT/report.json``, one PNG per failed run overlaying the baseline's trajectory and now's
(``OUT/plots/<run dir>.png``), and JUnit XML (one testcase per run and check) that GitLab, GitHub and
Jenkins display.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from sitl.analysis.metrics import json_safe
from sitl.regress.compare import CHANGED, IDENTICAL, NO_BASELINE, PLATFORM, Verdict
from sitl.regress.suite import TRAJECTORY_UNITS, Suite

KIND_TEXT = {IDENTICAL: "bit for bit", PLATFORM: "within the platform tolerance", CHANGED: "changed",
             NO_BASELINE: "no baseline", "": "bound"}


def _shown(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else str(value)
    return str(value)


def kinds_seen(verdicts: list[Verdict]) -> dict[str, int]:
    """How many comparisons with the baseline were identical, within the platform tolerance, or changed."""
    counts = {IDENTICAL: 0, PLATFORM: 0, CHANGED: 0, NO_BASELINE: 0}
    for verdict in verdicts:
        if verdict.kind in counts:
            counts[verdict.kind] += 1
    return counts


def write_markdown(path: Path, suite: Suite, verdicts: list[Verdict], provenance: list[dict], errors: dict[str, str],
                   summary: dict) -> None:
    failed = [v for v in verdicts if not v.passed]
    lines = [f"# Regression report: {suite.name}", "",
             f"Suite `{suite.path}` ({suite.mode}), {len(suite.runs)} runs, {len(verdicts)} checks: "
             f"**{len(failed)} failed**{'' if not errors else f', {len(errors)} runs did not fly'}. "
             f"Baseline `{summary['baseline']}`.", ""]
    counts = kinds_seen(verdicts)
    lines += ["Comparisons with the baseline: " + ", ".join(f"{n} {KIND_TEXT[k]}" for k, n in counts.items() if n)
              + ".", ""]
    lines += ["## What differs from the baseline's configuration", ""]
    if provenance:
        lines += ["| what | baseline | now | so |", "|---|---|---|---|"]
        lines += [f"| {p['what']} | `{p['baseline']}` | `{p['now']}` | {p['meaning']} |" for p in provenance]
    else:
        lines += ["Nothing: same suite, gain table, code version, scenarios and platform as the baseline, so every "
                  "difference below is a regression."]
    lines.append("")
    if errors:
        lines += ["## Runs that did not fly", ""] + [f"- `{run}`: {message}" for run, message in errors.items()] + [""]
    lines += ["## Checks", "", "| run | check | baseline | now | verdict |", "|---|---|---|---|---|"]
    order = sorted(verdicts, key=lambda v: (v.passed, v.run_id))
    for v in order:
        verdict = ("pass" if v.passed else "**FAIL**") + (f" ({KIND_TEXT[v.kind]})" if v.kind else "")
        lines.append(f"| `{v.run_id}` | {v.check} | {_shown(v.baseline)} | {_shown(v.now)} | {verdict} |")
    plots = summary.get("plots") or {}
    if plots:
        lines += ["", "## Failed runs, baseline and now", ""]
        lines += [f"![{run}]({Path(p).relative_to(path.parent).as_posix()})" for run, p in plots.items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_json(path: Path, summary: dict, verdicts: list[Verdict]) -> None:
    document = {**summary, "verdicts": [v.as_dict() for v in verdicts]}
    path.write_text(json.dumps(json_safe(document), indent=2, sort_keys=True, default=str) + "\n", encoding="utf-8")


def write_junit(path: Path, suite: Suite, verdicts: list[Verdict], errors: dict[str, str],
                wall_times: dict[str, float]) -> None:
    """JUnit XML: one <testsuite> (the suite), one <testcase> per run and check (classname = the run id), a
    <failure> for a check that did not hold, an <error> for a run that did not fly."""
    failures = sum(not v.passed for v in verdicts)
    cases = len(verdicts) + len(errors)
    total_time = sum(wall_times.values())
    root = ET.Element("testsuites", name="vfa-sitl regress", tests=str(cases), failures=str(failures),
                      errors=str(len(errors)), time=f"{total_time:.3f}")
    element = ET.SubElement(root, "testsuite", name=suite.name, tests=str(cases), failures=str(failures),
                            errors=str(len(errors)), skipped="0", time=f"{total_time:.3f}")
    per_run: dict[str, int] = {}
    for v in verdicts:
        per_run[v.run_id] = per_run.get(v.run_id, 0) + 1
    for v in verdicts:
        seconds = wall_times.get(v.run_id, 0.0) / max(per_run[v.run_id], 1)
        case = ET.SubElement(element, "testcase", classname=v.run_id, name=v.check, time=f"{seconds:.3f}")
        if not v.passed:
            failure = ET.SubElement(case, "failure", message=f"{v.run_id}: {v.check}: {v.detail}",
                                    type=v.kind or "bound")
            failure.text = f"baseline: {_shown(v.baseline)}\nnow: {_shown(v.now)}\n{v.detail}"
    for run_id, message in errors.items():
        case = ET.SubElement(element, "testcase", classname=run_id, name="run", time="0.000")
        error = ET.SubElement(case, "error", message=f"{run_id}: the run did not fly", type="run")
        error.text = message
    ET.indent(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


def plot_run(path: Path, run_id: str, baseline: dict[str, np.ndarray] | None, now: dict[str, np.ndarray],
             failed_checks: list[str]) -> None:
    """Baseline and now overlaid: A_z with its command, eta with its command, the two controlled surfaces."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = (("az", "az_cmd", "A_z"), ("eta", "eta_cmd", "eta"), ("u_ao", None, "u_ao (d_ao from trim)"),
              ("u_ec", None, "u_ec (d_ec from trim)"))
    fig = Figure(figsize=(10, 9))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True)
    for ax, (signal, command, label) in zip(axes, panels, strict=True):
        if baseline is not None:
            ax.plot(baseline["time_s"], baseline[signal], color="0.55", lw=2.2, label="baseline")
        ax.plot(now["time_s"], now[signal], color="tab:red", lw=1.0, label="now")
        if command is not None:
            ax.plot(now["time_s"], now[command], color="k", lw=0.8, ls="--", label="command (now)")
        ax.set_ylabel(f"{label} ({TRAJECTORY_UNITS[signal]})")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("simulation time (s)")
    fig.suptitle(f"{run_id}: " + "; ".join(failed_checks)[:160], fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
