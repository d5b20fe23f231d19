"""`vfa-fsw replay LOG.mcap`: the flight software's log replay, PX4-replay style (issue 27, item 2).

The sensor samples and ground commands a ``vfa-fsw run`` received, as its MCAP log recorded them, go
into the flight-software core (``fsw.core.FlightSoftwareCore``) open loop, period by period, and the
surface commands it computes are compared with those the run sent:

- the core is built from the run's configuration (``vfa/fsw/config``, ``vfa.FswConfig``) by
  ``fsw.core.core_from_run_options``, the construction the process uses, on the gain table of
  ``--gains`` (default: ``gain-table.json`` beside the log or in its parent directory, else the cached
  default table), with ``--adaptation KEY=VALUE`` changes on top of the override the run flew;
- each control period is one ``vfa/fsw/control`` message (``vfa.ControlTelemetry``), in ``seq`` order:
  its time, and its q, eta, A_z when it used a sample received for it (``missed_samples`` 0: the
  watchdog's rule, ``fsw.control.watchdog``), else no measurement, as the process's ``_control_cycle``
  does; controller internals are computed on the periods of the telemetry rate group, as in the process
  (``fsw.scheduler``);
- the ground commands applied are the accepted acknowledgements (``vfa/fsw/command_ack``) minus the
  cancelled ones (``vfa/fsw/command_cancel``), re-validated (``fsw.command_queue.validate_command``)
  against the logged limits and applied at the first control step at or after their effective time,
  in (effective time, command id) order, as ``CommandQueue.take_due`` hands them out; the
  ``command.applied`` events (``vfa/fsw/event``) must agree with that schedule.

Result: bit for bit (every period's five surfaces equal to the last bit), or the first divergence
(simulation time, channel, logged and replayed values) and the deviation over the run (largest
absolute difference per channel, periods that differ). Exit codes (``proto.exit_codes``): 0
identical, 1 diverged, 2 bad input (not an MCAP file, a log without what replay needs, a bad
``--gains`` or ``--adaptation``), each with one line on stderr naming the file, field or value.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import struct
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

TOOL_NAME = "vfa-fsw replay"
REPLAY_HELP = "replay a run's MCAP log through the flight-software core and compare its surface commands"
#: The five surface commands, in ``vfa.Surfaces`` / HIL_ACTUATOR_CONTROLS order, and their units.
SURFACE_CHANNELS: tuple[str, ...] = ("d_ac", "d_ao", "d_ec", "d_eo", "thrust")
SURFACE_UNITS: dict[str, str] = {"d_ac": "rad", "d_ao": "rad", "d_ec": "rad", "d_eo": "rad", "thrust": "lbf"}
MCAP_MAGIC = b"\x89MCAP0\r\n"
GAIN_TABLE_FILE = "gain-table.json"   # what vfa-sitl run writes beside its log


class ReplayInputError(ValueError):
    """Replay cannot start: the log, the gain table or an option is not what it needs (exit 2)."""


# --------------------------------------------------------------------------- the comparison

def _bits(value: float) -> bytes:
    return struct.pack("<d", float(value))


@dataclass(frozen=True)
class Divergence:
    """The first surface command that differs: when, which channel, logged and replayed values."""

    sim_time_us: int
    channel: str
    logged: float
    replayed: float

    def to_dict(self) -> dict[str, Any]:
        return {"sim_time_s": self.sim_time_us / 1e6, "sim_time_us": self.sim_time_us, "channel": self.channel,
                "unit": SURFACE_UNITS[self.channel], "logged": self.logged, "replayed": self.replayed}


@dataclass
class SurfaceComparison:
    """Logged against replayed surface commands, period by period: bit-identical or not, the first
    divergence, the largest absolute difference per channel and how many periods differ (in any
    channel). A NaN on one side only differs by infinity; the same NaN on both sides does not differ."""

    periods: int = 0
    periods_differing: int = 0
    first_divergence: Divergence | None = None
    max_abs_difference: dict[str, float] = field(default_factory=lambda: dict.fromkeys(SURFACE_CHANNELS, 0.0))

    def add(self, sim_time_us: int, logged: Sequence[float], replayed: Sequence[float]) -> bool:
        """One period's five surfaces; whether they are bit-identical."""
        if len(logged) != len(SURFACE_CHANNELS) or len(replayed) != len(SURFACE_CHANNELS):
            raise ValueError(f"surfaces: expected {len(SURFACE_CHANNELS)} values per side, got "
                             f"{len(logged)} logged and {len(replayed)} replayed")
        self.periods += 1
        identical = True
        for name, a, b in zip(SURFACE_CHANNELS, logged, replayed, strict=True):
            a, b = float(a), float(b)
            if _bits(a) == _bits(b):
                continue
            identical = False
            if math.isnan(a) and math.isnan(b):
                difference = 0.0
            elif math.isnan(a) or math.isnan(b):
                difference = math.inf
            else:
                difference = abs(a - b)
            self.max_abs_difference[name] = max(self.max_abs_difference[name], difference)
            if self.first_divergence is None:
                self.first_divergence = Divergence(int(sim_time_us), name, a, b)
        if not identical:
            self.periods_differing += 1
        return identical

    @property
    def identical(self) -> bool:
        return self.periods_differing == 0


# --------------------------------------------------------------------------- the log

@dataclass
class ReplayLog:
    """What replay reads from a log."""

    path: Path
    config: Any                        # vfa.FswConfig
    control: list[Any]                 # vfa.ControlTelemetry, seq order
    acks: list[Any]                    # vfa.CommandAck
    cancels: list[Any]                 # vfa.CancelReply
    events: list[Any]                  # vfa.Event of vfa/fsw/event
    truncated: bool = False


def _read_records(path: Path, topics: list[str]) -> tuple[list[tuple[str, bytes]], bool]:
    """(topic, payload) of every message on ``topics`` in file order; whether the file was truncated."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    wanted = set(topics)
    try:
        with open(path, "rb") as stream:
            start = stream.read(len(MCAP_MAGIC))
    except OSError as error:
        raise ReplayInputError(f"LOG: {path}: cannot read ({error.strerror or error})") from None
    if start != MCAP_MAGIC:
        what = "it is empty" if not start else "it does not start with the MCAP magic bytes \\x89MCAP0\\r\\n"
        raise ReplayInputError(f"LOG: {path}: not an MCAP file ({what})")
    records: list[tuple[str, bytes]] = []
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)
            if reader.get_summary() is None:
                raise McapError("no summary section")
            for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
                records.append((channel.topic, message.data))
            return records, False
        except (McapError, EOFError, ValueError, OSError, struct.error):   # a killed logger's file
            records.clear()
    with open(path, "rb") as stream:
        try:
            for _schema, channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                if channel.topic in wanted:
                    records.append((channel.topic, message.data))
        except Exception:   # the cut end of a killed writer's file: keep what came before it
            pass
    return records, True


def read_replay_log(path: Path) -> ReplayLog:
    """The configuration, control telemetry, command acknowledgements, cancels and events of ``path``;
    ``ReplayInputError`` naming what is missing or broken."""
    from google.protobuf.message import DecodeError

    from proto.topics import (
        COMMAND_ACK_KEY,
        COMMAND_CANCEL_KEY,
        CONTROL_KEY,
        FSW_CONFIG_KEY,
        FSW_EVENT_KEY,
        TOPIC_BY_KEY,
    )

    topics = [FSW_CONFIG_KEY, CONTROL_KEY, COMMAND_ACK_KEY, COMMAND_CANCEL_KEY, FSW_EVENT_KEY]
    records, truncated = _read_records(path, topics)
    decoded: dict[str, list[Any]] = {key: [] for key in topics}
    for topic, payload in records:
        message_type = TOPIC_BY_KEY[topic].message_type
        try:
            decoded[topic].append(message_type.FromString(payload))
        except DecodeError as error:
            raise ReplayInputError(f"LOG: {path}: a {topic} message is not a {message_type.DESCRIPTOR.full_name} "
                                   f"({len(payload)} bytes): {error}") from None
    configs = decoded[FSW_CONFIG_KEY]
    if not configs:
        raise ReplayInputError(
            f"LOG: {path}: no {FSW_CONFIG_KEY} message: the log does not record the flight software's run "
            "configuration (rate, controller, engine, set-points, adaptation, gain table), which replay needs; "
            "logs of vfa-fsw before issue 27 do not have it")
    if len(configs) > 1:
        raise ReplayInputError(f"LOG: {path}: {len(configs)} {FSW_CONFIG_KEY} messages: the log holds several "
                               "flight-software runs; replay takes a log of one")
    control = sorted(decoded[CONTROL_KEY], key=lambda message: message.seq)
    if not control:
        raise ReplayInputError(f"LOG: {path}: no {CONTROL_KEY} message: no control period to replay")
    if control[0].seq != 0:
        raise ReplayInputError(f"LOG: {path}: {CONTROL_KEY} starts at seq {control[0].seq}, not 0: the first "
                               f"{control[0].seq} control periods are missing and replay needs every one")
    for before, after in zip(control, control[1:], strict=False):
        if after.seq != before.seq + 1:
            raise ReplayInputError(
                f"LOG: {path}: {CONTROL_KEY} seq {before.seq} -> {after.seq} ({after.seq - before.seq - 1} missing) "
                f"at sim t={after.sim_time_us / 1e6:.6f} s: replay needs every control period")
        if after.sim_time_us <= before.sim_time_us:
            raise ReplayInputError(f"LOG: {path}: {CONTROL_KEY} seq {after.seq}: sim_time_us {after.sim_time_us} us "
                                   f"does not follow {before.sim_time_us} us")
    return ReplayLog(path, configs[0], control, decoded[COMMAND_ACK_KEY], decoded[COMMAND_CANCEL_KEY],
                     decoded[FSW_EVENT_KEY], truncated)


# --------------------------------------------------------------------------- commands

def applied_commands(log: ReplayLog, limits: Any) -> dict[int, list[Any]]:
    """Control-period index -> the ``AcceptedCommand``s applied in it, in application order: the accepted
    acknowledgements minus the cancelled commands, re-validated against ``limits``, each at the first
    step at or after its effective time; checked against the ``command.applied`` events."""
    from fsw.command_queue import AcceptedCommand, validate_command

    accepted: dict[int, Any] = {}
    for ack in log.acks:
        if ack.accepted and ack.command_id:
            if ack.command_id in accepted:
                raise ReplayInputError(f"LOG: {log.path}: command {ack.command_id} is acknowledged twice")
            accepted[ack.command_id] = ack
    cancelled = {entry.command_id for reply in log.cancels if reply.accepted for entry in reply.cancelled}
    times = [message.sim_time_us for message in log.control]
    schedule: dict[int, list[tuple[int, int, AcceptedCommand]]] = {}
    predicted: dict[int, int] = {}   # command id -> step time
    for command_id, ack in sorted(accepted.items()):
        if command_id in cancelled:
            continue
        outcome = validate_command(ack.command, limits)
        if not isinstance(outcome, AcceptedCommand):
            raise ReplayInputError(f"LOG: {log.path}: command {command_id} was accepted by the flight software but "
                                   f"is refused now: {outcome.reason}")
        effective = int(ack.effective_sim_time_us)
        index = bisect.bisect_left(times, effective)
        if index == len(times):
            continue   # its step never ran (the run ended first)
        command = replace(outcome, command_id=command_id, effective_sim_time_us=effective)
        schedule.setdefault(index, []).append((effective, command_id, command))
        predicted[command_id] = times[index]
    events: dict[int, int] = {}
    for event in log.events:
        if event.code != "command.applied":
            continue
        text = event.text.removeprefix("command ")
        identifier = text.partition(":")[0]
        if identifier.isdigit():
            events[int(identifier)] = int(event.sim_time_us)
    if events:
        for command_id, step_us in sorted(events.items()):
            if command_id not in accepted:
                raise ReplayInputError(f"LOG: {log.path}: command {command_id} was applied at sim t="
                                       f"{step_us / 1e6:.6f} s but its acknowledgement is not on vfa/fsw/command_ack")
            if predicted.get(command_id) != step_us:
                where = (f"sim t={predicted[command_id] / 1e6:.6f} s" if command_id in predicted
                         else "no step (cancelled or after the last period)")
                raise ReplayInputError(
                    f"LOG: {log.path}: command {command_id}: the command.applied event says sim "
                    f"t={step_us / 1e6:.6f} s, its acknowledgement's effective_sim_time_us "
                    f"{accepted[command_id].effective_sim_time_us} us gives {where}")
        unapplied = sorted(set(predicted) - set(events))
        if unapplied:
            raise ReplayInputError(f"LOG: {log.path}: commands {', '.join(map(str, unapplied))} were due within the "
                                   "run but no command.applied event says they were applied")
    return {index: [command for *_, command in sorted(entries, key=lambda entry: entry[:2])]
            for index, entries in schedule.items()}


# --------------------------------------------------------------------------- the core from the log

def _run_options(config: Any, extra_adaptation: list[str]) -> Any:
    from fsw.run_config import RunOptions
    from proto.adaptation import AdaptationError, merge_overrides, parse_override_arg, parse_overrides
    from proto.mavlink_endpoint import LinkAddress, LinkAddressError, parse_link_address
    from proto.topics import CONTROLLER_MODE_NAME_BY_VALUE

    try:
        logged = parse_overrides([parse_override_arg(text) for text in config.adaptation_override],
                                 "vfa/fsw/config adaptation_override")
    except AdaptationError as error:
        raise ReplayInputError(f"LOG: {error}") from None
    try:
        extra = parse_overrides([parse_override_arg(text) for text in extra_adaptation], "--adaptation")
        override = merge_overrides(logged, extra, "--adaptation")
    except AdaptationError as error:
        raise ReplayInputError(str(error)) from None
    controller = CONTROLLER_MODE_NAME_BY_VALUE.get(config.mode)
    if controller is None:
        raise ReplayInputError(f"LOG: vfa/fsw/config mode: unknown controller mode value {config.mode}")
    try:
        link = parse_link_address(config.link)
    except LinkAddressError:
        link = LinkAddress("udp", "replay", 0)   # informational only: replay opens no link
    return RunOptions(link=link, rate_hz=config.rate_hz, controller=controller,
                      failsafe_periods=config.failsafe_periods, az_cmd_ft_s2=config.az_cmd,
                      eta_cmd_rad=config.eta_cmd if config.HasField("eta_cmd") else None, engine=config.engine,
                      adaptation=override, zenoh_namespace=config.session or None)


def _gain_table(gains: str | None, log: ReplayLog) -> tuple[Any, str]:
    """(the table, where it came from)."""
    from fsw.gain_table import GainTableError, load_gain_table

    if gains is not None:
        try:
            return load_gain_table(gains), gains
        except GainTableError as error:
            raise ReplayInputError(f"--gains: {error}") from None
    for directory in (log.path.parent, log.path.parent.parent):
        candidate = directory / GAIN_TABLE_FILE
        if candidate.is_file():
            try:
                table = load_gain_table(candidate)
            except GainTableError:
                continue
            if table.content_sha256 == log.config.gain_table_sha256:
                return table, str(candidate)
    from fsw.gain_cache import cached_gain_table

    path, table = cached_gain_table(quiet=True)
    return table, str(path)


# --------------------------------------------------------------------------- replay

@dataclass
class ReplayResult:
    log: Path
    gains: str
    gain_table_sha256_logged: str
    gain_table_sha256_used: str
    version_logged: str
    version_used: str
    engine: str
    adaptation_override: tuple
    comparison: SurfaceComparison
    commands_applied: int
    wall_time_s: float
    truncated: bool

    def to_dict(self) -> dict[str, Any]:
        comparison = self.comparison
        divergence = comparison.first_divergence
        return {
            "log": str(self.log), "gains": self.gains,
            "gain_table_sha256": {"logged": self.gain_table_sha256_logged, "used": self.gain_table_sha256_used,
                                  "equal": self.gain_table_sha256_logged == self.gain_table_sha256_used},
            "version": {"logged": self.version_logged, "used": self.version_used,
                        "equal": self.version_logged == self.version_used},
            "engine": self.engine,
            "adaptation_override": {name: value for name, value in self.adaptation_override},
            "periods": comparison.periods, "identical": comparison.identical,
            "first_divergence": None if divergence is None else divergence.to_dict(),
            "max_abs_difference": dict(comparison.max_abs_difference), "units": dict(SURFACE_UNITS),
            "periods_differing": comparison.periods_differing, "commands_applied": self.commands_applied,
            "log_truncated": self.truncated, "wall_time_s": self.wall_time_s,
        }


def replay(path: Path, gains: str | None = None, adaptation: Sequence[str] = ()) -> ReplayResult:
    """Replay the log at ``path`` (module docstring); ``ReplayInputError`` when it cannot."""
    from fsw.control.flight_controller import Measurement
    from fsw.core import core_from_run_options
    from fsw.scheduler import RateGroupSchedule
    from fsw.telemetry import VERSION
    from proto.channels import CommandLimits, CommandLimitsError

    started = time.perf_counter()
    log = read_replay_log(path)
    config = log.config
    options = _run_options(config, list(adaptation))
    table, gains_used = _gain_table(gains, log)
    try:
        core = core_from_run_options(list(table.points), options)
        schedule = RateGroupSchedule(config.rate_hz, config.telemetry_rate_hz, config.health_rate_hz)
    except ValueError as error:
        raise ReplayInputError(str(error)) from None
    try:
        limits = CommandLimits({limit.channel: (limit.minimum, limit.maximum) for limit in config.command_limits})
    except CommandLimitsError as error:
        raise ReplayInputError(f"LOG: vfa/fsw/config command_limits: {error}") from None
    due = applied_commands(log, limits)
    comparison = SurfaceComparison()
    for index, message in enumerate(log.control):
        tick = core.counters.steps
        new_sample = message.missed_samples == 0   # the watchdog's rule (fsw.control.watchdog)
        measurement = Measurement(message.q, message.eta, message.az) if new_sample else None
        cycle = core.cycle(message.sim_time_us, measurement, due.get(index, ()),
                           with_internals=schedule.telemetry.due(tick))
        surfaces = message.surface_cmd
        comparison.add(message.sim_time_us, (surfaces.d_ac, surfaces.d_ao, surfaces.d_ec, surfaces.d_eo,
                                             surfaces.thrust), [float(value) for value in cycle.surfaces])
    return ReplayResult(path, gains_used, config.gain_table_sha256, table.content_sha256, config.version, VERSION,
                        options.engine, options.adaptation, comparison, core.counters.commands_applied,
                        time.perf_counter() - started, log.truncated)


# --------------------------------------------------------------------------- command line

def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vfa-fsw replay``."""
    parser.add_argument("log", metavar="LOG.mcap", help="the MCAP log of a vfa-fsw run (vfa-ground log, vfa-sitl run)")
    parser.add_argument("--gains", default=None, metavar="FILE",
                        help=f"the gain table to replay with (default: {GAIN_TABLE_FILE} beside the log or in its "
                             "parent directory when its sha256 is the logged one, else the cached default table)")
    parser.add_argument("--adaptation", action="append", default=[], metavar="KEY=VALUE",
                        help="change one adaptation parameter on top of the override the run flew (repeatable; "
                             "proto/adaptation.py: gamma_lambda, gamma_psi, gamma_m, gamma_scale, ...)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(item) for item in value]
    return value


def human_summary(result: ReplayResult) -> str:
    """A few lines with units."""
    data = result.to_dict()
    comparison = result.comparison
    lines = [f"replayed {comparison.periods} control periods of {result.log} in {result.wall_time_s:.2f} s "
             f"({result.commands_applied} ground commands applied, engine {result.engine})"]
    sha = data["gain_table_sha256"]
    lines.append(f"gain table: {result.gains} (sha256 {sha['used'][:12]}..., "
                 f"{'the logged one' if sha['equal'] else 'logged ' + sha['logged'][:12] + '...: DIFFERENT'})")
    if not data["version"]["equal"]:
        lines.append(f"software version: logged {result.version_logged}, replaying {result.version_used}")
    if result.adaptation_override:
        shown = ", ".join(f"{name}={value}" for name, value in result.adaptation_override)
        lines.append(f"adaptation override: {shown}")
    divergence = comparison.first_divergence
    if divergence is None:
        lines.append("identical: every period's five surface commands equal the logged ones bit for bit")
        return "\n".join(lines)
    unit = SURFACE_UNITS[divergence.channel]
    lines.append(f"DIVERGED: first at sim t={divergence.sim_time_us / 1e6:.6f} s on {divergence.channel}: logged "
                 f"{divergence.logged!r} {unit}, replayed {divergence.replayed!r} {unit} (difference "
                 f"{abs(divergence.replayed - divergence.logged):.3g} {unit})")
    lines.append(f"{comparison.periods_differing} of {comparison.periods} periods differ; max |difference|: "
                 + ", ".join(f"{name} {value:.3g} {SURFACE_UNITS[name]}"
                             for name, value in comparison.max_abs_difference.items()))
    return "\n".join(lines)


def replay_command(args: argparse.Namespace) -> int:
    """``vfa-fsw replay``: 0 identical, 1 diverged, 2 bad input."""
    from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_USAGE

    try:
        result = replay(Path(args.log), args.gains, args.adaptation)
    except ReplayInputError as error:
        print(f"{TOOL_NAME}: {error}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        print(json.dumps(_json_safe(result.to_dict()), allow_nan=False))
    else:
        print(human_summary(result))
    return EXIT_OK if result.comparison.identical else EXIT_FAILED
