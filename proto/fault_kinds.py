"""The registry of fault kinds: one entry per kind of a scenario's ``[[faults]]`` timeline, the one place a
kind is defined (project issue 26, item 4; spec sitl.md, "Scenarios and the launcher", "Failure behaviour").

Per kind: its name (``[[faults]] kind``, ``FaultEvent.kind``, the ``fault.<kind>.start|end`` events and
``active_faults`` of the truth), what it acts on (its target: the link, the sensors or the actuators), the
scenario fields it takes beyond the common ones (``COMMON_FAULT_FIELDS``), with their meaning and units,
and whether a compiled stretch of the in-process loop (``sitl.run.inprocess``, engine "compiled") may run
while it is active: if not, the periods it is active run through the Python step, which applies it.

Every user reads a kind from here: the scenario loader and writer (``proto.scenario``), the fault
injector that applies it (``simulator.faults``, which refuses to import if a kind has no handler), the
lockstep check of the simulator (``simulator.core``) and the compiled in-process loop. Adding a fault is
its entry here, its ``FaultEvent`` field if it takes a new one, and its code in ``simulator.faults``;
tests/test_proto_fault_kinds.py loads, injects and flies every kind. Unknown names fail loudly
(:class:`UnknownFaultKind`). This module imports nothing but the standard library.
"""

from __future__ import annotations

from dataclasses import dataclass

TARGET_LINK = "link"            # the sensor samples do not reach the flight software
TARGET_SENSORS = "sensors"      # what the sensors report
TARGET_ACTUATORS = "actuators"  # what the control surfaces do with their command
TARGETS: tuple[str, ...] = (TARGET_LINK, TARGET_SENSORS, TARGET_ACTUATORS)

#: The fields every ``[[faults]]`` entry takes (``FaultEvent.time_s``, ``.kind``, ``.duration_s``): the fault
#: is active on ``time_s <= t < time_s + duration_s`` (seconds of simulation time).
COMMON_FAULT_FIELDS: tuple[str, ...] = ("time_s", "kind", "duration_s")


class UnknownFaultKind(ValueError):
    """A fault-kind name that the registry does not have."""


@dataclass(frozen=True)
class FaultField:
    """A scenario field a kind takes beyond the common ones: an array of numbers, also the ``FaultEvent``
    attribute of that name (a tuple of floats); kinds that do not take it carry ``default``."""

    name: str                                 # the [[faults]] key and the FaultEvent attribute
    meaning: str
    components: tuple[tuple[str, str], ...]   # (name, unit) per element, in order
    default: tuple[float, ...]                # its value when absent (and on the kinds without it)
    minimum: float | None = None              # inclusive lower bound of every element


@dataclass(frozen=True)
class FaultKind:
    """One fault kind."""

    name: str                          # [[faults]] kind, FaultEvent.kind
    target: str                        # TARGETS: what it acts on
    fields: tuple[FaultField, ...]     # the scenario fields beyond COMMON_FAULT_FIELDS
    compiled_stretch: bool             # a compiled stretch (sitl.run.inprocess) may run while it is active
    description: str

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)


#: Multipliers on the controlled surfaces u_p (vfa-model.md, "Actuators and uncertainty").
EFFECTIVENESS = FaultField("effectiveness", "actuator effectiveness multipliers on the controlled surfaces",
                           (("d_ao", "unitless"), ("d_ec", "unitless")), default=(1.0, 1.0), minimum=0.0)

LINK_DROP = "link_drop"
SENSOR_FREEZE = "sensor_freeze"
ACTUATOR_DEGRADATION = "actuator_degradation"

#: The kinds, in the order they are listed to users.
FAULT_KIND_REGISTRY: tuple[FaultKind, ...] = (
    FaultKind(LINK_DROP, TARGET_LINK, (), compiled_stretch=False,
              description="the sensor samples of the period are lost (the simulator does not send them); the "
                          "flight software's watchdog and failsafe see the loss"),
    FaultKind(SENSOR_FREEZE, TARGET_SENSORS, (), compiled_stretch=False,
              description="the measurement keeps the values of the first frozen period (fresh time and "
                          "sequence number)"),
    FaultKind(ACTUATOR_DEGRADATION, TARGET_ACTUATORS, (EFFECTIVENESS,), compiled_stretch=True,
              description="the plant's actuator effectiveness multipliers [d_ao, d_ec] become the fault's "
                          "(the last active one wins; (1, 1) when none is active)"),
)

FAULT_KINDS: tuple[str, ...] = tuple(kind.name for kind in FAULT_KIND_REGISTRY)
FAULT_KIND_BY_NAME: dict[str, FaultKind] = {kind.name: kind for kind in FAULT_KIND_REGISTRY}
#: The kinds a compiled stretch may run under (``sitl.run.inprocess``); the others run their periods in Python.
COMPILED_STRETCH_KINDS: frozenset[str] = frozenset(kind.name for kind in FAULT_KIND_REGISTRY if kind.compiled_stretch)
#: Every field a kind takes beyond the common ones, each once, in registry order.
EXTRA_FAULT_FIELDS: tuple[FaultField, ...] = tuple(
    {f.name: f for kind in FAULT_KIND_REGISTRY for f in kind.fields}.values())


def _check_registry(registry: tuple[FaultKind, ...]) -> None:
    """Names are unique, targets known, fields neither common nor defined twice differently, defaults the
    right length (at import: a bad edit fails at once)."""
    names = [kind.name for kind in registry]
    if len(set(names)) != len(names):
        raise AssertionError(f"proto.fault_kinds: two kinds share a name ({names})")
    by_field: dict[str, FaultField] = {}
    for kind in registry:
        if kind.target not in TARGETS:
            raise AssertionError(f"proto.fault_kinds: kind {kind.name!r} has target {kind.target!r}, "
                                 f"not one of {TARGETS}")
        for fault_field in kind.fields:
            if fault_field.name in COMMON_FAULT_FIELDS:
                raise AssertionError(f"proto.fault_kinds: kind {kind.name!r}: {fault_field.name!r} is a common field")
            if by_field.setdefault(fault_field.name, fault_field) != fault_field:
                raise AssertionError(f"proto.fault_kinds: field {fault_field.name!r} is defined twice differently")
            if len(fault_field.default) != len(fault_field.components):
                raise AssertionError(f"proto.fault_kinds: field {fault_field.name!r}: default and components "
                                     "differ in length")


_check_registry(FAULT_KIND_REGISTRY)


def fault_kind(name: str) -> FaultKind:
    """The kind called ``name``; :class:`UnknownFaultKind` naming it and the known ones otherwise."""
    try:
        return FAULT_KIND_BY_NAME[name]
    except (KeyError, TypeError):
        raise UnknownFaultKind(f"fault kind must be one of {FAULT_KINDS}, got {name!r}") from None
