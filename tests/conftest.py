"""Shared fixtures: a small verified gain table (9-11 deg) built once per test session."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SEED_SCENARIO = REPO / "scenarios" / "seed-fig1.toml"


@pytest.fixture(scope="session")
def small_gain_table_path(tmp_path_factory) -> Path:
    from fsw.design.gain_table import build_gain_table, write_gain_table
    from fsw.design.parameters import DesignParams

    params = dataclasses.replace(DesignParams(), eta_min_deg=9.0, eta_max_deg=11.0, eta_step_deg=0.5)
    path = tmp_path_factory.mktemp("gains") / "gain-table-9-11.json"
    write_gain_table(build_gain_table(params), path)
    return path


@pytest.fixture(scope="session")
def small_points(small_gain_table_path):
    from fsw.control.gains import load_controller_points

    return load_controller_points(small_gain_table_path)


@pytest.fixture(scope="session")
def seed_scenario():
    from proto.scenario import load_scenario

    return load_scenario(SEED_SCENARIO)


@pytest.fixture(scope="session")
def default_gain_table():
    """The default design (8-14 deg every 0.5 deg), as `vfa-sitl run` builds it."""
    from fsw.design.gain_table import build_gain_table

    return build_gain_table()


@pytest.fixture(scope="session")
def default_points(default_gain_table):
    from fsw.control.gains import points_from_table

    return points_from_table(default_gain_table)
