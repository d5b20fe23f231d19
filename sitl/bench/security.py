"""Attack figures of the MAVLink link (docs/security.md, "Attack figures"; project issue 10).

Runs a short lockstep scenario (6 s of the seed airframe, three A_z steps queued through the ground
command path, paced at 1x real time so that the attack lands mid-run) through ``vfa-sim serve``
and ``vfa-fsw run`` (``sitl.bench.processes.ProcessPair``, each pair its own session), once clean
and once under attack, signed; then the same with an ``--insecure`` (unsigned) pair::

    python -m sitl.bench.security [--frames N] [--json]

The attacker is one UDP socket on 127.0.0.1 (its own port). It sends ``N`` datagrams of every
kind of ``ATTACK_KINDS`` (built by ``sitl.bench.attack_frames``) to the simulator's port and ``N`` to the
flight software's, shuffled and paced, from simulation time ``ATTACK_START_SIM_S`` on, while the run
goes on. Each datagram is one frame or garbage, so every one ends in exactly one counter. What is expected:

- signed simulator (a server: no source lock when signed, every frame is checked): the drop
  reason of the kind (``SIGNED_SERVER_REASON``): unsigned, bad_signature, replayed, foreign,
  malformed;
- flight software (a client: it hears only its server's address) and unsigned simulator (locked to
  its first peer's address): ``foreign``, every datagram, before it is parsed;
- both: the plant trajectory (``trajectory_sha256``) equal to the clean run's, exit 0, the run
  completed, no hostile content reaching the logic (``non_finite_controls``, ``out_of_window``,
  ``config_changes_ignored``, ``poweroff_ignored`` as in the clean run), and
  ``rx_datagrams == rx_packets + sum(dropped)``.

The figures are counter deltas (attack run minus clean run). Exit status 0 if every check holds,
1 if one does not (the figures are printed either way), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import random
import secrets
import shutil
import socket
import tempfile
import textwrap
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from proto import mavlink_link
from proto.mavlink_endpoint import DropReason
from sitl.bench.attack_frames import ATTACK_KINDS, RECEIVERS, SIGNED_SERVER_REASON, attack_frames, recorded_frames
from sitl.bench.processes import ProcessPair

DEFAULT_FRAMES_PER_KIND = 100
MAX_FRAMES_PER_KIND = 250            # per kind and per process: at most 16 x 2 x 250 = 8000 datagrams a run
SCENARIO_DURATION_S = 6.0
SPEEDUP = 1.0                        # lockstep paced at real time: the attack lands mid-run
BURST_DATAGRAMS = 16                 # the attacker sends this many, then sleeps BURST_PAUSE_S (no socket overflow)
BURST_PAUSE_S = 0.004
LINK_UP_TIMEOUT_S = 30.0
ATTACK_START_SIM_S = 1.0             # the attack starts once the run is this far (the A_z step at 1.5 s follows)
STATUS_TIMEOUT_S = 5.0
RUN_GRACE_S = 90.0                   # start-up and end of a run on top of its paced duration

PROCESSES = ("sim", "fsw")
DROP_REASONS = tuple(reason.value for reason in DropReason)

#: Counters of the processes' logic that hostile content would move if it got past the link.
SIM_LOGIC_COUNTERS = ("non_finite_controls", "unexpected_answers")
FSW_LOGIC_COUNTERS = ("out_of_window", "config_changes_ignored", "poweroff_ignored", "ignored_messages",
                      "samples_before_config")


def send_paced(datagrams: list[tuple[int, bytes]], source: socket.socket) -> int:
    """Send ``(port, datagram)`` pairs to 127.0.0.1 in bursts; how many could not be sent."""
    failed = 0
    for index, (port, datagram) in enumerate(datagrams):
        try:
            source.sendto(datagram, ("127.0.0.1", port))
        except OSError:
            failed += 1
        if index % BURST_DATAGRAMS == BURST_DATAGRAMS - 1:
            time.sleep(BURST_PAUSE_S)
    return failed


# -- the runs ------------------------------------------------------------------------------------

def write_scenario(directory: Path, duration_s: float = SCENARIO_DURATION_S) -> Path:
    """The bench's scenario: the seed airframe and uncertainty at eta 10 deg, A_z steps at 1.5, 3 and 4.5 s."""
    path = directory / "security-bench.toml"
    path.write_text(textwrap.dedent(f"""\
        [scenario]
        name = "security-bench"
        description = "attack figures of the MAVLink link (sitl.bench.security)"
        duration_s = {duration_s}
        evaluation_start_s = 0.0
        [trim]
        eta_deg = 10.0
        [uncertainty]
        preset = "seed"
        scale = 0.3
        [simulation]
        control_rate_hz = 100.0
        [[commands]]
        time_s = 0.0
        eta_deg = 10.0
        [[commands]]
        time_s = 0.0
        az = 0.0
        [[commands]]
        time_s = 1.5
        az = -1.0
        [[commands]]
        time_s = 3.0
        az = -2.0
        [[commands]]
        time_s = 4.5
        az = -1.0
    """))
    return path


def default_gain_table(directory: Path) -> Path:
    """A copy of the default gain table (``fsw.gain_cache``: built only on a cache miss)."""
    from fsw.gain_cache import cached_gain_table

    target = directory / "gain-table.json"
    shutil.copyfile(cached_gain_table()[0], target)
    return target


def _status_time_s(session: Any) -> float | None:
    """The flight software's simulation time (its status), None if it does not answer."""
    from ground.command_client import query_status

    try:
        return query_status(session, timeout_s=STATUS_TIMEOUT_S).sim_time_us / 1e6
    except Exception:  # noqa: BLE001 - a figure, not a condition of the run
        return None


def wait_link_up(session: Any, timeout_s: float = LINK_UP_TIMEOUT_S, sim_time_s: float = 0.0) -> bool:
    """Whether the flight software reports its MAVLink link up, at simulation time ``sim_time_s`` or
    later, within ``timeout_s``."""
    from ground.command_client import query_status

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            status = query_status(session, timeout_s=STATUS_TIMEOUT_S)
            if status.link_up and status.sim_time_us >= sim_time_s * 1e6:
                return True
        except Exception:  # noqa: BLE001 - not answering yet
            pass
        time.sleep(0.05)
    return False


@dataclass
class RunRecord:
    """One process pair's run: exit codes, summaries, and what the attacker did during it."""

    exit_codes: tuple[int | None, int | None]
    sim: dict[str, Any]
    fsw: dict[str, Any]
    sent: dict[str, dict[str, int]] = field(default_factory=dict)   # receiver -> kind -> datagrams
    send_failed: int = 0
    link_up: bool = True
    attack_sim_time_s: tuple[float | None, float | None] = (None, None)
    running_after_attack: bool | None = None
    errors: list[str] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        return bool(self.sim.get("completed")) and self.exit_codes == (0, 0)


def _read_summary(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def run_pair_under_attack(scenario: Path, gains: Path, workdir: Path, insecure: bool, frames_per_kind: int,
                          seed: int, key_hex: str | None) -> RunRecord:
    """One run; ``frames_per_kind`` 0: clean. The replay frames are signed before the processes start."""
    rng = random.Random(seed)
    key = bytes.fromhex(key_hex) if key_hex else secrets.token_bytes(mavlink_link.SIGNING_KEY_BYTES)
    recorded = {name: recorded_frames(key, role, frames_per_kind) for name, role in RECEIVERS.items()}
    time.sleep(0.01)   # the processes start strictly after the recording
    pair = ProcessPair(scenario, gains, workdir, lockstep=True, speedup=SPEEDUP, insecure=insecure,
                       signing_key_hex=None if insecure else key_hex)
    timeout_s = SCENARIO_DURATION_S / SPEEDUP + RUN_GRACE_S
    record = RunRecord((None, None), {}, {})
    with pair, pair.observer() as session, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        attacker.bind(("127.0.0.1", 0))
        try:
            pair.start_with_scenario_commands()
        except Exception as error:  # noqa: BLE001 - reported with the figures; the pair is stopped on exit
            record.errors.append(f"start: {type(error).__name__}: {error}")
            return record
        if frames_per_kind > 0:
            record.link_up = wait_link_up(session, sim_time_s=ATTACK_START_SIM_S)
            ports = {"sim": pair.link_port, "fsw": pair.fsw_bind_port}
            datagrams: list[tuple[int, bytes]] = []
            for name, role in RECEIVERS.items():
                frames = attack_frames(key, role, frames_per_kind, rng, recorded[name])
                record.sent[name] = {kind: len(batch) for kind, batch in frames.items()}
                datagrams += [(ports[name], datagram) for batch in frames.values() for datagram in batch]
            rng.shuffle(datagrams)
            started_s = _status_time_s(session)
            record.send_failed = send_paced(datagrams, attacker)
            record.running_after_attack = pair.sim.poll() is None and pair.fsw.poll() is None
            record.attack_sim_time_s = (started_s, _status_time_s(session))
        record.exit_codes = pair.wait(timeout_s)
    record.sim, record.fsw = _read_summary(pair.sim_summary_path), _read_summary(pair.fsw_summary_path)
    if record.exit_codes != (0, 0):
        record.errors.append(f"exit codes (sim, fsw) {record.exit_codes}; vfa-sim stderr: "
                             f"{pair.stderr('sim')[-800:]!r}; vfa-fsw stderr: {pair.stderr('fsw')[-800:]!r}")
    return record


# -- figures -------------------------------------------------------------------------------------

def link_counters(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The endpoint counters of a summary (``link_counters``; ``rx_datagrams`` may be missing)."""
    counters = dict(summary.get("link_counters") or {})
    dropped = counters.get("dropped") or summary.get("dropped") or {}
    counters["dropped"] = {reason: int(dropped.get(reason, 0)) for reason in DROP_REASONS}
    return counters


def datagram_balance(counters: Mapping[str, Any]) -> int | None:
    """``rx_datagrams - rx_packets - sum(dropped)``: 0 for one-frame datagrams; None without rx_datagrams."""
    if counters.get("rx_datagrams") is None:
        return None
    return int(counters["rx_datagrams"]) - int(counters.get("rx_packets", 0)) - sum(counters["dropped"].values())


def expected_drops(sent: Mapping[str, int], reason_of: Callable[[str], str]) -> dict[str, int]:
    expected = dict.fromkeys(DROP_REASONS, 0)
    for kind, count in sent.items():
        expected[reason_of(kind)] += count
    return expected


def figures(clean: RunRecord, attack: RunRecord, signed: bool) -> dict[str, Any]:
    """The attack run against the clean one: counter deltas, expectations, checks."""
    processes: dict[str, Any] = {}
    checks: dict[str, bool] = {}
    summaries = {"sim": (clean.sim, attack.sim), "fsw": (clean.fsw, attack.fsw)}
    logic_counters = {"sim": SIM_LOGIC_COUNTERS, "fsw": FSW_LOGIC_COUNTERS}
    for name in PROCESSES:
        clean_summary, attack_summary = summaries[name]
        before, after = link_counters(clean_summary), link_counters(attack_summary)
        delta = {reason: after["dropped"][reason] - before["dropped"][reason] for reason in DROP_REASONS}
        if name == "sim" and signed:
            def reason_of(kind: str) -> str:
                return SIGNED_SERVER_REASON[kind]
        else:   # the UDP source lock: the client's server only, an unsigned server's first peer only
            def reason_of(kind: str) -> str:
                return DropReason.FOREIGN.value
        expected = expected_drops(attack.sent.get(name, {}), reason_of)
        logic = {counter: {"clean": clean_summary.get(counter), "attack": attack_summary.get(counter)}
                 for counter in logic_counters[name]}
        processes[name] = {
            "sent": sum(attack.sent.get(name, {}).values()),
            "dropped_clean": before["dropped"], "dropped_attack": after["dropped"],
            "dropped_by_attack": delta, "expected_dropped_by_attack": expected,
            "rx_datagrams": {"clean": before.get("rx_datagrams"), "attack": after.get("rx_datagrams")},
            "rx_packets": {"clean": before.get("rx_packets"), "attack": after.get("rx_packets")},
            "datagram_balance": {"clean": datagram_balance(before), "attack": datagram_balance(after)},
            "logic_counters": logic,
        }
        checks[f"{name}_drops_as_expected"] = delta == expected
        balance = processes[name]["datagram_balance"]["attack"]
        checks[f"{name}_every_datagram_counted_once"] = balance is None or balance == 0
        checks[f"{name}_logic_untouched"] = all(value["clean"] == value["attack"] for value in logic.values())
    clean_hash, attack_hash = clean.sim.get("trajectory_sha256"), attack.sim.get("trajectory_sha256")
    checks.update({
        "clean_run_completed": clean.completed,
        "attack_run_completed": attack.completed,
        "final_answer_received": bool(attack.sim.get("final_answer_received")),
        "trajectory_unchanged": clean_hash is not None and clean_hash == attack_hash,
        "attack_landed_mid_run": bool(attack.link_up and attack.running_after_attack),
        "every_datagram_sent": attack.send_failed == 0,
    })
    return {
        "signed": signed,
        "exit_codes": {"clean": dict(zip(PROCESSES, clean.exit_codes, strict=True)),
                       "attack": dict(zip(PROCESSES, attack.exit_codes, strict=True))},
        "completed": {"clean": clean.completed, "attack": attack.completed},
        "end_reason": {"sim": attack.sim.get("end_reason"), "fsw": attack.fsw.get("end_reason")},
        "trajectory_sha256": {"clean": clean_hash, "attack": attack_hash},
        "trajectory_unchanged": checks["trajectory_unchanged"],
        "attack_sim_time_s": list(attack.attack_sim_time_s),
        "sent": attack.sent,
        "processes": processes,
        "checks": checks,
        "ok": all(checks.values()),
        "errors": clean.errors + attack.errors,
    }


def benchmark(workdir: Path, gains: Path, frames_per_kind: int, seed: int) -> dict[str, Any]:
    """Clean and attacked runs, signed then unsigned; the figures."""
    scenario = write_scenario(workdir)
    key_hex = secrets.token_hex(mavlink_link.SIGNING_KEY_BYTES)
    result: dict[str, Any] = {
        "scenario": {"duration_s": SCENARIO_DURATION_S, "speedup": SPEEDUP, "clock": "lockstep",
                     "commands": "eta 10 deg; A_z 0, -1, -2, -1 ft/s^2 at 0, 1.5, 3, 4.5 s"},
        "frames_per_kind_per_process": frames_per_kind,
        "seed": seed,
        "kinds": {kind: {"description": text, "signed_simulator_drops_as": SIGNED_SERVER_REASON[kind]}
                  for kind, text in ATTACK_KINDS.items()},
    }
    for label, insecure in (("signed", False), ("insecure", True)):
        clean = run_pair_under_attack(scenario, gains, workdir / f"{label}-clean", insecure, 0, seed,
                                      None if insecure else key_hex)
        attack = run_pair_under_attack(scenario, gains, workdir / f"{label}-attack", insecure, frames_per_kind,
                                       seed, None if insecure else key_hex)
        result[label] = figures(clean, attack, signed=not insecure)
    result["ok"] = result["signed"]["ok"] and result["insecure"]["ok"]
    return result


# -- output --------------------------------------------------------------------------------------

def _table(rows: list[list[str]]) -> str:
    widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) if index == 0 else cell.rjust(width)
                       for index, (cell, width) in enumerate(zip(row, widths, strict=True))).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * width for width in widths))
    return "\n".join(lines)


def render(result: Mapping[str, Any]) -> str:
    """The figures as readable tables."""
    frames = result["frames_per_kind_per_process"]
    out = [f"MAVLink attack figures: {result['scenario']['duration_s']:g} s lockstep at "
           f"{result['scenario']['speedup']:g}x, {frames} datagrams of each kind to each process "
           f"(simulator and flight software), from 127.0.0.1:<attacker port>", ""]
    rows = [["kind", "sent/process", "signed sim drops as", "fsw, insecure sim"]]
    rows += [[kind, str(frames), info["signed_simulator_drops_as"], "foreign (address lock)"]
             for kind, info in result["kinds"].items()]
    out += [_table(rows), ""]
    for label in ("signed", "insecure"):
        run = result[label]
        out.append(f"{label}: exit codes clean {run['exit_codes']['clean']}, attack {run['exit_codes']['attack']}; "
                   f"completed {run['completed']['attack']}; trajectory unchanged {run['trajectory_unchanged']}; "
                   f"attack during sim time {_span(run['attack_sim_time_s'])}")
        rows = [["counter", "sim clean", "sim attack", "sim expected", "fsw clean", "fsw attack", "fsw expected"]]
        sim, fsw = run["processes"]["sim"], run["processes"]["fsw"]
        for reason in DROP_REASONS:
            rows.append([f"dropped.{reason}", *(str(process[key][reason]) for process in (sim, fsw) for key in
                                                ("dropped_clean", "dropped_attack", "expected_dropped_by_attack"))])
        for counter in ("rx_datagrams", "rx_packets", "datagram_balance"):
            expected = "0" if counter == "datagram_balance" else ""
            rows.append([counter, str(sim[counter]["clean"]), str(sim[counter]["attack"]), expected,
                         str(fsw[counter]["clean"]), str(fsw[counter]["attack"]), expected])
        for name, process in (("sim", sim), ("fsw", fsw)):
            for counter, values in process["logic_counters"].items():
                row = [f"{name}.{counter}", "", "", "", "", "", ""]
                offset = 1 if name == "sim" else 4
                row[offset], row[offset + 1], row[offset + 2] = str(values["clean"]), str(values["attack"]), "=clean"
                rows.append(row)
        out += [_table(rows)]
        failed = [name for name, passed in run["checks"].items() if not passed]
        out += [f"checks: {'all pass' if not failed else 'FAILED: ' + ', '.join(failed)}"]
        out += [f"error: {error}" for error in run["errors"]]
        out.append("")
    out.append("result: " + ("every check passes" if result["ok"] else "a check FAILED"))
    return "\n".join(out)


def _span(span: list[float | None]) -> str:
    start, end = span
    if start is None or end is None:
        return "unknown"
    return f"{start:.2f}..{end:.2f} s"


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.bench.security``: print the figures (text, or ``--json``)."""
    parser = argparse.ArgumentParser(prog="python -m sitl.bench.security", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES_PER_KIND, metavar="N",
                        help=f"datagrams of each kind to each process (1..{MAX_FRAMES_PER_KIND}, "
                             f"default {DEFAULT_FRAMES_PER_KIND})")
    parser.add_argument("--seed", type=int, default=0, help="seed of the attacker's random choices (default 0)")
    parser.add_argument("--gains", default=None, help="gain table (default: the default table, from the cache)")
    parser.add_argument("--workdir", default=None, help="keep the processes' files here (default: a temp dir)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if not 1 <= args.frames <= MAX_FRAMES_PER_KIND:
        parser.error(f"--frames: expected 1..{MAX_FRAMES_PER_KIND}, got {args.frames}")
    with tempfile.TemporaryDirectory(prefix="vfa-bench-security-") as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        gains = Path(args.gains) if args.gains else default_gain_table(workdir)
        result = benchmark(workdir, gains, args.frames, args.seed)
    print(json.dumps(result, indent=2) if args.json else render(result))
    return 0 if result["ok"] else 1


__all__ = ["benchmark", "main", "send_paced"]

if __name__ == "__main__":
    raise SystemExit(main())
