"""The discretized gain schedule is built once per (points, step, sub-steps) in a process (project issue
26, item 7: a campaign worker's runs repeated it, 4 matrix exponentials per point): the same table again
reuses it, a changed table or rate does not, the cache is bounded, and two controllers never share their
interpolation buffers."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from fsw.control import flight_controller as fc_module
from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement


def _counting(monkeypatch) -> list[int]:
    calls: list[int] = []
    compute = fc_module._discretized_entries

    def counted(points, step_s, substeps):
        calls.append(len(points))
        return compute(points, step_s, substeps)

    monkeypatch.setattr(fc_module, "_discretized_entries", counted)
    monkeypatch.setattr(fc_module, "_schedule_entries", {})
    return calls


def test_the_same_table_is_discretized_once_and_flies_the_same(monkeypatch, small_points):
    calls = _counting(monkeypatch)
    config = ControllerConfig(engine="python")
    first, second = FlightController(small_points, config), FlightController(small_points, config)
    assert len(calls) == 1
    assert np.array_equal(first.schedule.table, second.schedule.table)
    assert first.schedule.table is not second.schedule.table            # each has its own buffers
    eta = float(small_points[2].trim_state[5])
    a = first.step(Measurement(0.01, eta + 0.002, 0.3), Commands(-1.0, eta, True))
    b = second.step(Measurement(0.01, eta + 0.002, 0.3), Commands(-1.0, eta, True))
    assert np.array_equal(a.surfaces, b.surfaces)
    monkeypatch.setattr(fc_module, "_schedule_entries", {})
    fresh = FlightController(small_points, config)                       # recomputed: the same numbers
    assert len(calls) == 2 and np.array_equal(fresh.schedule.table, first.schedule.table)


def test_another_rate_or_a_changed_gain_is_discretized_again(monkeypatch, small_points):
    calls = _counting(monkeypatch)
    FlightController(small_points, ControllerConfig(engine="python"))
    FlightController(small_points, ControllerConfig(engine="python", rate_hz=200.0))
    assert len(calls) == 2
    changed = list(small_points)
    g2 = changed[1].rd2
    changed[1] = replace(changed[1], rd2=replace(g2, L=g2.L * (1.0 + 1e-12)))     # one gain, one ulp-ish
    FlightController(changed, ControllerConfig(engine="python"))
    assert len(calls) == 3


def test_the_cache_is_bounded(monkeypatch, small_points):
    calls = _counting(monkeypatch)
    for k in range(fc_module.SCHEDULE_CACHE_SIZE + 3):
        FlightController(small_points, ControllerConfig(engine="python", rate_hz=100.0 + 10.0 * k))
    assert len(calls) == fc_module.SCHEDULE_CACHE_SIZE + 3
    assert len(fc_module._schedule_entries) == fc_module.SCHEDULE_CACHE_SIZE
    table = FlightController(small_points, ControllerConfig(engine="python")).schedule.table
    assert math.isfinite(float(np.sum(table)))
