"""The flight software's status as ``vfa-ground status`` prints it for a person (issue 25, item 11).

Every value carries its unit, in the units people use at the CLI edge (README, "units"): the
commands in the units of their channels (``proto/channels.py``: A_z in ft/s^2, eta in deg, not the
radians of the wire), times in s, the rate in Hz, counts as counts ("3 commands"), sequence numbers
said to be numbers; names, booleans (yes/no) and enumerations (the mode's and clock's names) as
words. A field whose name ends in its wire unit (``sim_time_us``, ``uptime_s``, ``rate_hz``,
``spin_us``) is shown without that suffix, in the unit printed after the value. ``--json`` keeps
the wire values (``proto/vfa.proto``) and adds ``eta_cmd_deg`` and ``sim_time_s``.

:data:`STATUS_FIELDS` and :data:`REALTIME_FIELDS` have one entry per field of ``vfa.Status`` and
``vfa.RealtimeSetup``; a field added to the .proto without one is printed with "(unit not known
to vfa-ground)" until it gets one (``tests/test_ground_cli_hostile.py`` fails meanwhile).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from google.protobuf import json_format
from google.protobuf.message import Message

from proto.channels import CHANNEL_AZ, CHANNEL_BY_NAME, CHANNEL_ETA
from proto.generated import vfa_pb2
from proto.topics import CONTROLLER_MODE_NAME_BY_VALUE

UNSET = "(unset)"
UNKNOWN_UNIT = "(unit not known to vfa-ground)"

Formatter = tuple[str, Callable[[Any], str]]   # (label, wire value -> text with its unit)


def _yes_no(value: bool) -> str:
    return "yes" if value else "no"


def _text(value: str) -> str:
    return value if value else "(none)"


def _count(noun: str) -> Callable[[int], str]:
    return lambda value: f"{value} {noun}"


def _channel_value(channel: str) -> Callable[[float], str]:
    spec = CHANNEL_BY_NAME[channel]
    return lambda wire_value: f"{spec.from_wire(wire_value):g} {spec.unit}"


def _clock_name(value: int) -> str:
    name = vfa_pb2.ClockMode.Name(value) if value in vfa_pb2.ClockMode.values() else f"unknown ({value})"
    return name.removeprefix("CLOCK_MODE_").lower()


def _mode_name(value: int) -> str:
    return CONTROLLER_MODE_NAME_BY_VALUE.get(value, "unspecified")


STATUS_FIELDS: dict[str, Formatter] = {
    "sim_time_us": ("sim_time", lambda us: f"{us / 1e6:.6f} s"),
    "seq": ("seq", lambda n: f"{n} (status reply number, from 0)"),
    "process": ("process", _text),
    "version": ("version", _text),
    "mode": ("mode", _mode_name),
    "failsafe": ("failsafe", _yes_no),
    "adaptation_frozen": ("adaptation_frozen", _yes_no),
    "az_cmd": ("az_cmd", _channel_value(CHANNEL_AZ)),
    "eta_cmd": ("eta_cmd", _channel_value(CHANNEL_ETA)),
    "clock": ("clock", _clock_name),
    "rate_hz": ("rate", lambda hz: f"{hz:g} Hz"),
    "link_up": ("link_up", _yes_no),
    "last_sensor_seq": ("last_sensor_seq", lambda n: f"{n} (VFA_SENSORS sample number)"),
    "gain_table_id": ("gain_table_id", _text),
    "commands_accepted": ("commands_accepted", _count("commands")),
    "commands_rejected": ("commands_rejected", _count("commands")),
    "pending_commands": ("pending_commands", _count("commands")),
    "commands_cancelled": ("commands_cancelled", _count("commands")),
    "uptime_s": ("uptime", lambda s: f"{s:.3f} s (wall clock)"),
    "session": ("session", lambda namespace: namespace or "(no namespace)"),
    "realtime": ("realtime", lambda _message: ""),   # a message: its fields follow, one per line (MESSAGE_FIELDS)
}

REALTIME_FIELDS: dict[str, Formatter] = {
    "requested": ("requested", _yes_no),
    "scheduler_policy": ("scheduler_policy", _text),
    "scheduler_priority": ("scheduler_priority", lambda n: f"{n} (static priority)"),
    "memory_locked": ("memory_locked", _yes_no),
    "cpu_affinity": ("cpu_affinity", lambda cpus: "CPUs " + ", ".join(str(cpu) for cpu in cpus) if cpus
                     else "(none)"),
    "cpu_pinned": ("cpu_pinned", _yes_no),
    "gc_mode": ("gc_mode", _text),
    "spin_us": ("spin", lambda us: f"{us:g} us"),
    "fallback_reasons": ("fallback_reasons", lambda reasons: "; ".join(reasons) if reasons else "(none)"),
    "helper_threads_raised": ("helper_threads_raised", _count("threads")),
}

MESSAGE_FIELDS: dict[str, dict[str, Formatter]] = {"vfa.RealtimeSetup": REALTIME_FIELDS}


def _field_lines(message: Message, formats: dict[str, Formatter], indent: str) -> list[str]:
    lines = []
    for descriptor in message.DESCRIPTOR.fields:
        label, format_value = formats.get(descriptor.name, (descriptor.name, None))
        value = getattr(message, descriptor.name)
        if descriptor.message_type is not None and not descriptor.is_repeated:
            if not message.HasField(descriptor.name):   # absent when unset (realtime, in lockstep)
                lines.append(f"{indent}{label}: {UNSET}")
                continue
            lines.append(f"{indent}{label}:")
            lines.extend(_field_lines(value, MESSAGE_FIELDS.get(descriptor.message_type.full_name, {}),
                                      indent + "  "))
        elif format_value is None:
            lines.append(f"{indent}{label}: {json_format.MessageToDict(message).get(descriptor.json_name, value)} "
                         f"{UNKNOWN_UNIT}")
        else:
            lines.append(f"{indent}{label}: {format_value(value)}")
    return lines


def status_lines(status: vfa_pb2.Status) -> list[str]:
    """The text of ``vfa-ground status``: a heading, then one line per ``vfa.Status`` field with its
    unit (a message field's own fields indented below it, or ``(unset)``)."""
    heading = (f"vfa-fsw answered: mode {_mode_name(status.mode)}, sim t={status.sim_time_us / 1e6:.6f} s")
    return [heading, *_field_lines(status, STATUS_FIELDS, "  ")]


def status_json_extras(status: vfa_pb2.Status) -> dict[str, Any]:
    """What ``status --json`` adds to the wire fields: the mode's name and, named by their units, the
    eta command in deg and the simulation time in s."""
    return {"mode_name": _mode_name(status.mode),
            "eta_cmd_deg": CHANNEL_BY_NAME[CHANNEL_ETA].from_wire(status.eta_cmd),
            "sim_time_s": status.sim_time_us / 1e6}
