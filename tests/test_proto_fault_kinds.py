"""The fault-kind registry (proto.fault_kinds, project issue 26, item 4): the scenario loader takes exactly
its kinds and their fields, unknown names fail loudly, a broken registry fails its self-check, the fault
injector applies every kind, and the compiled in-process loop runs its stretches under exactly the kinds
whose ``compiled_stretch`` says so. Every test iterates the registry: a kind added there is checked here."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import replace

import pytest

from proto import fault_kinds
from proto.fault_kinds import (
    COMMON_FAULT_FIELDS,
    EXTRA_FAULT_FIELDS,
    FAULT_KIND_REGISTRY,
    FAULT_KINDS,
    FaultKind,
    UnknownFaultKind,
    fault_kind,
)
from proto.scenario import FaultEvent, Scenario, ScenarioError, parse_scenario, scenario_to_toml
from simulator import faults as simulator_faults
from simulator.faults import FaultInjector
from simulator.scenario_plant import build_plant
from tests.conftest import SEED_SCENARIO

REGISTRY_IDS = [kind.name for kind in FAULT_KIND_REGISTRY]


def _seed_table() -> dict:
    with SEED_SCENARIO.open("rb") as f:
        return tomllib.load(f)


def _field_value(spec: fault_kinds.FaultField) -> list[float]:
    """A value of an extra field other than its default (0.5 per element: within every field's bounds)."""
    value = [0.5] * len(spec.components)
    assert tuple(value) != spec.default, spec.name
    return value


def _fault_table(kind: FaultKind, time_s: float = 1.0, duration_s: float = 2.0) -> dict:
    return {"time_s": time_s, "kind": kind.name, "duration_s": duration_s,
            **{spec.name: _field_value(spec) for spec in kind.fields}}


def _fault_event(kind: FaultKind, time_s: float, duration_s: float) -> FaultEvent:
    return FaultEvent(time_s, kind.name, duration_s, **{spec.name: tuple(_field_value(spec)) for spec in kind.fields})


def test_the_extra_fields_are_fault_event_fields_with_the_registry_default():
    event_fields = {f.name: f for f in dataclasses.fields(FaultEvent)}
    assert tuple(event_fields)[:3] == ("time_s", "kind", "duration_s") == COMMON_FAULT_FIELDS
    assert set(event_fields) == {*COMMON_FAULT_FIELDS, *(spec.name for spec in EXTRA_FAULT_FIELDS)}
    for spec in EXTRA_FAULT_FIELDS:
        assert event_fields[spec.name].default == spec.default, spec.name


@pytest.mark.parametrize("kind", FAULT_KIND_REGISTRY, ids=REGISTRY_IDS)
def test_the_scenario_loader_takes_each_kind_with_its_fields(kind: FaultKind):
    table = _seed_table()
    table["faults"] = [_fault_table(kind)]
    (event,) = parse_scenario(table).faults
    assert event == _fault_event(kind, 1.0, 2.0)
    for spec in EXTRA_FAULT_FIELDS:   # the fields of other kinds keep their default
        if spec.name not in kind.field_names:
            assert getattr(event, spec.name) == spec.default
    # ... and writes it back
    scenario = parse_scenario(table)
    assert parse_scenario(tomllib.loads(scenario_to_toml(scenario))).faults == scenario.faults


def test_the_scenario_loader_accepts_exactly_the_registry_s_kinds():
    from proto import scenario as scenario_module

    assert scenario_module.FAULT_KINDS == FAULT_KINDS == tuple(kind.name for kind in FAULT_KIND_REGISTRY)
    table = _seed_table()
    table["faults"] = [{"time_s": 1.0, "kind": "nope", "duration_s": 1.0}]
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.kind.*'nope'") as refused:
        parse_scenario(table)
    for name in FAULT_KINDS:   # the message lists the known kinds
        assert name in str(refused.value)


@pytest.mark.parametrize("name", ["nope", "", None, ["link_drop"]])
def test_an_unknown_kind_fails_loudly(name):
    with pytest.raises(UnknownFaultKind, match="fault kind must be one of") as refused:
        fault_kind(name)
    assert repr(name) in str(refused.value) and all(known in str(refused.value) for known in FAULT_KINDS)
    assert isinstance(refused.value, ValueError)
    if isinstance(name, str):
        with pytest.raises(UnknownFaultKind, match=repr(name)):
            FaultInjector([FaultEvent(0.0, name, 1.0)])


def test_every_kind_is_found_by_its_name():
    for kind in FAULT_KIND_REGISTRY:
        assert fault_kind(kind.name) is kind


def test_a_broken_registry_fails_its_self_check():
    first = FAULT_KIND_REGISTRY[0]
    with pytest.raises(AssertionError, match="two kinds share a name"):
        fault_kinds._check_registry((*FAULT_KIND_REGISTRY, replace(first, description="again")))
    with pytest.raises(AssertionError, match="target"):
        fault_kinds._check_registry((replace(first, target="wings"),))
    common = fault_kinds.FaultField("time_s", "a common field", (("t", "s"),), (0.0,))
    with pytest.raises(AssertionError, match="common field"):
        fault_kinds._check_registry((replace(first, fields=(common,)),))
    short = replace(fault_kinds.EFFECTIVENESS, default=(1.0,))
    with pytest.raises(AssertionError, match="length"):
        fault_kinds._check_registry((replace(first, fields=(short,)),))
    fault_kinds._check_registry(FAULT_KIND_REGISTRY)   # the registry itself passes


def test_the_injector_refuses_to_import_without_a_handler_for_a_kind(monkeypatch):
    assert sorted(simulator_faults.HANDLED_KINDS) == sorted(FAULT_KINDS)
    monkeypatch.setattr(simulator_faults, "FAULT_KINDS", (*FAULT_KINDS, "new_fault"))
    with pytest.raises(AssertionError, match="new_fault"):
        simulator_faults._check_handlers()


def _injected_periods(scenario: Scenario, faults: tuple[FaultEvent, ...], periods: int = 3) -> list[tuple]:
    """What the fault injector makes of each period: (measurement, sensors lost, plant effectiveness, kinds)."""
    plant = build_plant(scenario)
    injector = FaultInjector(faults)
    h = 1.0 / scenario.control_rate_hz
    out = []
    for k in range(periods):
        sample = injector.sample(plant, k * h)
        out.append((sample.measurement, sample.sensors_lost, tuple(plant.config.actuator.effectiveness),
                    sample.active_kinds))
        plant.advance(plant.last_command, h)
    return out


@pytest.mark.parametrize("kind", FAULT_KIND_REGISTRY, ids=REGISTRY_IDS)
def test_the_injector_applies_each_kind(seed_scenario, kind: FaultKind):
    """Each kind, active from the start, changes what the injector gives (the measurement, its loss or the
    plant's actuators) against the same periods without it: a kind without code would change nothing."""
    scenario = replace(seed_scenario, noise_std=(0.001, 0.0005, 0.02), noise_seed=5)
    clean = _injected_periods(scenario, ())
    faulted = _injected_periods(scenario, (_fault_event(kind, 0.0, 10.0),))
    assert all(period[3] == (kind.name,) for period in faulted)
    assert [p[:3] for p in faulted] != [p[:3] for p in clean], kind.name


class _AlwaysReadyCore:
    def can_compile_next_period(self) -> bool:
        return True


@pytest.mark.parametrize("kind", FAULT_KIND_REGISTRY, ids=REGISTRY_IDS)
def test_a_compiled_stretch_starts_while_a_kind_is_active_as_its_flag_says(seed_scenario, kind: FaultKind):
    """``sitl.run.inprocess._Stretches.can_start`` (the compiled loop's gate) with a core that allows a stretch:
    it starts under the kind exactly when ``compiled_stretch`` is set, once the Python step applied the
    fault to the plant; with no fault active it starts."""
    from sitl.run.inprocess import _Stretches

    plant = build_plant(seed_scenario)
    injector = FaultInjector((_fault_event(kind, 0.0, 10.0),))
    injector.sample(plant, 0.0)   # the Python step of period 0 applies the fault
    stretches = object.__new__(_Stretches)   # the gate only: no compiled loop needed
    stretches.plant, stretches.core = plant, _AlwaysReadyCore()
    assert stretches.can_start(1, injector, 0.01) is kind.compiled_stretch
    assert stretches.can_start(1, FaultInjector(()), 0.01) is (plant.config.actuator.effectiveness == (1.0, 1.0))


@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
@pytest.mark.parametrize("kind", FAULT_KIND_REGISTRY, ids=REGISTRY_IDS)
def test_the_compiled_loop_runs_stretches_under_exactly_the_kinds_that_allow_them(seed_scenario, small_points,
                                                                                   kind: FaultKind):
    """A short compiled in-process run with the kind active from 0.5 s to the end: compiled periods after
    its start only if the kind allows a stretch (the Python step runs its periods otherwise)."""
    from sitl.run.inprocess import run_inprocess

    start_s, duration_s = 0.5, 1.0
    scenario = replace(seed_scenario, duration_s=duration_s, commands=(),
                       faults=(_fault_event(kind, start_s, 10.0),))
    steps_before = round(start_s * scenario.control_rate_hz)   # periods 0 .. steps_before - 1: no fault
    summary = run_inprocess(scenario, small_points, engine="compiled").summary
    assert summary["engine"] == "compiled" and not summary["diverged"]
    if kind.compiled_stretch:
        assert summary["compiled_periods"] > steps_before, summary["compiled_periods"]
    else:
        assert 0 < summary["compiled_periods"] < steps_before, summary["compiled_periods"]
