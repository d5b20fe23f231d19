"""Shared fixtures: a small verified gain table (9-11 deg) built once per test session, and a
private gain-table cache directory for the session."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings as hypothesis_settings

# Property and fuzz tests (hypothesis): random examples on a developer's machine, to keep finding new
# cases; under CI (CI set, as CI services do) a fixed, derandomized set, so that a run on a clean
# clone passes or fails the same way every time. A case found locally goes into a plain test.
hypothesis_settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    hypothesis_settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]
# The behaviour tests' common aircraft: the seed study at the margin-calibrated scale (0.3), where every
# controller flies. The paper's Fig. 1 scenario (seed-fig1.toml, scale 0.95) fails the baseline by design;
# tests/test_sitl_seed_study.py flies it.
SEED_SCENARIO = REPO / "scenarios" / "seed-fig1-calibrated.toml"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The ``compose`` tests (tests/test_compose_up.py: a Docker engine, an image build, minutes) run only
    when a marker expression names them, as ``.ci/run``'s compose stage does (``-m compose``)."""
    if "compose" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="a compose test: run with -m compose (the compose stage of .ci/run)")
    for item in items:
        if "compose" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session", autouse=True)
def private_gain_table_cache(tmp_path_factory) -> Iterator[Path]:
    """Hermetic tests: the gain-table cache (fsw/gain_cache.py) of this session is a fresh temporary
    directory, set in os.environ so the subprocesses the tests start use it too."""
    from fsw.gain_cache import CACHE_DIR_ENV
    from proto.cache_dirs import JIT_CACHE_DIR_ENV, cache_root

    # The compiled kernels' cache is content-addressed (proto.cache_dirs.jit_source_key): the tests
    # share the user's, so that a session does not compile them again.
    os.environ.setdefault(JIT_CACHE_DIR_ENV, str(cache_root() / "jit"))
    previous = os.environ.get(CACHE_DIR_ENV)
    directory = tmp_path_factory.mktemp("vfa-cache")
    os.environ[CACHE_DIR_ENV] = str(directory)
    yield directory
    if previous is None:
        os.environ.pop(CACHE_DIR_ENV, None)
    else:
        os.environ[CACHE_DIR_ENV] = previous


@pytest.fixture(scope="session")
def small_gain_table_path(tmp_path_factory) -> Path:
    from fsw.design.gain_table import build_gain_table
    from fsw.design.parameters import DesignParams
    from fsw.gain_table import write_gain_table

    params = dataclasses.replace(DesignParams(), eta_min_deg=9.0, eta_max_deg=11.0, eta_step_deg=0.5)
    path = tmp_path_factory.mktemp("gains") / "gain-table-9-11.json"
    write_gain_table(build_gain_table(params), path)
    return path


@pytest.fixture(scope="session")
def small_points(small_gain_table_path):
    from fsw.gain_table import load_gain_table

    return list(load_gain_table(small_gain_table_path).points)


@pytest.fixture(scope="session")
def trim_sample(small_points):
    """(a measurement at the trim of the small table's 10 deg point, that point)."""
    from fsw.control.flight_controller import Measurement

    point = small_points[2]
    return Measurement(0.0, float(point.trim_state[5]), 0.0), point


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
    return list(default_gain_table.points)
