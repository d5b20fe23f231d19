"""Failure injection from a scenario's fault timeline (spec sitl.md, "Scenarios and the launcher",
"Failure behaviour"; PX4 keeps failure injection in a module of its own, so does this simulator).

A fault is active on ``time_s <= t < time_s + duration_s`` (1e-9 s tolerance on the start, the
same as the command timeline). At each control period, before the sensors are sampled:

- ``actuator_degradation``: the plant's actuator effectiveness multipliers [d_ao, d_ec] become
  the fault's (back to (1, 1) when no degradation is active; the last listed wins);
- ``sensor_freeze``: the measurement keeps the values of the first frozen period (the sample
  still gets a fresh time and sequence number);
- ``link_drop``: the sensor samples of the period are lost (the simulator does not send them).

The sensors are sampled every period, frozen or lost or not, so that the sensor-noise sequence
does not depend on the faults.

The kinds are the registry ``proto.fault_kinds`` (project issue 26, item 4); this module handles each
(``HANDLED_KINDS``, checked against the registry at import) and the injector refuses a kind it does not
know.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from proto.fault_kinds import ACTUATOR_DEGRADATION, EFFECTIVENESS, FAULT_KINDS, LINK_DROP, SENSOR_FREEZE, fault_kind
from proto.scenario import FaultEvent
from simulator.plant import Plant

START_TOLERANCE_S = 1e-9
NO_DEGRADATION = EFFECTIVENESS.default

#: The kinds :meth:`FaultInjector.sample` applies: every kind of the registry (checked below).
HANDLED_KINDS: tuple[str, ...] = (ACTUATOR_DEGRADATION, SENSOR_FREEZE, LINK_DROP)


def _check_handlers() -> None:
    """Every registry kind has its code here (at import: a kind added without it fails at once)."""
    missing = [name for name in FAULT_KINDS if name not in HANDLED_KINDS]
    unknown = [name for name in HANDLED_KINDS if name not in FAULT_KINDS]
    if missing or unknown:
        raise AssertionError(f"simulator.faults: fault kinds without a handler {missing}, "
                             f"handlers of no kind {unknown}")


_check_handlers()


@dataclass(frozen=True)
class FaultedSample:
    """One period's measurement after the faults, and which faults were active."""

    measurement: tuple[float, float, float]   # (q rad/s, eta rad, A_z ft/s^2) as the sensors report it
    active: tuple[FaultEvent, ...]
    sensors_lost: bool                         # a link_drop is active: the sample must not be delivered

    @property
    def active_kinds(self) -> tuple[str, ...]:
        """The kinds of the active faults, in timeline order (duplicates removed)."""
        return tuple(dict.fromkeys(fault.kind for fault in self.active))


class FaultInjector:
    """Applies a fault timeline to a plant, one control period at a time (call in time order)."""

    def __init__(self, faults: Sequence[FaultEvent]) -> None:
        self.faults = tuple(faults)
        for fault in self.faults:
            fault_kind(fault.kind)   # an unknown kind fails loudly (proto.fault_kinds.UnknownFaultKind)
        self._frozen_measurement: tuple[float, float, float] | None = None

    def active_at(self, t_s: float) -> tuple[FaultEvent, ...]:
        """The faults active at simulation time ``t_s``."""
        return tuple(fault for fault in self.faults
                     if fault.time_s <= t_s + START_TOLERANCE_S < fault.time_s + fault.duration_s)

    def sample(self, plant: Plant, t_s: float) -> FaultedSample:
        """Apply the faults due at ``t_s`` to ``plant``, sample its sensors, freeze or drop the sample."""
        if not self.faults:
            return FaultedSample(plant.sensors(), (), False)
        active = self.active_at(t_s)
        effectiveness = NO_DEGRADATION
        for fault in active:
            if fault.kind == ACTUATOR_DEGRADATION:
                effectiveness = fault.effectiveness
        if effectiveness != plant.config.actuator.effectiveness:
            plant.set_actuator_effectiveness(effectiveness)
        measurement = plant.sensors()
        if any(fault.kind == SENSOR_FREEZE for fault in active):
            if self._frozen_measurement is None:
                self._frozen_measurement = measurement
            measurement = self._frozen_measurement
        else:
            self._frozen_measurement = None
        sensors_lost = any(fault.kind == LINK_DROP for fault in active)
        return FaultedSample(measurement, active, sensors_lost)
