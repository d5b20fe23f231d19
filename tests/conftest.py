"""Shared fixtures: a small verified gain table (9-11 deg) and the default one, each built once per test
run, and a private gain-table cache directory for the run.

Under pytest-xdist (the lanes of ``python -m tests.lanes``) a run has several worker processes, each a
pytest session of its own: what is expensive is built once for all of them, in the run's shared temporary
directory, under a file lock (:func:`built_once`), and the others load it."""

from __future__ import annotations

import dataclasses
import fcntl
import multiprocessing.util
import os
import subprocess
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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


def run_shared_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary directory of the whole run: under pytest-xdist the workers' base directories
    (``popen-gw0``, ...) share their parent; without it, the session's own."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@contextmanager
def run_lock(tmp_path_factory: pytest.TempPathFactory, name: str) -> Iterator[Path]:
    """An exclusive lock, across the run's worker processes, on ``name`` in the run's shared directory."""
    directory = run_shared_dir(tmp_path_factory) / name
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield directory
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """``name``'s file in the run's shared directory, made by ``build(path)`` by the first worker that
    asks (under the run lock); the others wait for it and get the same file."""
    with run_lock(tmp_path_factory, name) as directory:
        path = directory / name
        if not path.exists():
            temporary = directory / f".{name}.{os.getpid()}.tmp"
            build(temporary)
            os.replace(temporary, path)
        return path


class ProcessBoundaryError(AssertionError):
    """A test not marked ``sitl`` tried to start a process."""


@pytest.fixture(autouse=True)
def markers_say_the_truth(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 24, item 6: every test that crosses a process boundary is marked ``sitl`` (or ``compose``), so
    the fast lane is what it says. In any other test, starting a process (``subprocess``, ``os.fork``,
    ``os.posix_spawn``, multiprocessing's spawn, and so Dask) fails the test, naming it. The time side of
    the rule (a fast test takes under a few seconds) is checked by ``python -m tests.marker_check``."""
    if request.node.get_closest_marker("sitl") or request.node.get_closest_marker("compose"):
        return
    nodeid = request.node.nodeid

    def refuse(*_args, **_kwargs):
        raise ProcessBoundaryError(f"{nodeid} starts a process but is not marked sitl: mark it "
                                   "@pytest.mark.sitl (pyproject.toml's markers), or keep it in one process")

    monkeypatch.setattr(subprocess.Popen, "_execute_child", refuse)
    monkeypatch.setattr(multiprocessing.util, "spawnv_passfds", refuse)   # spawn and forkserver start methods
    monkeypatch.setattr(os, "fork", refuse)
    monkeypatch.setattr(os, "posix_spawn", refuse)
    monkeypatch.setattr(os, "posix_spawnp", refuse)


@pytest.fixture(scope="session", autouse=True)
def private_gain_table_cache(tmp_path_factory) -> Iterator[Path]:
    """Hermetic tests: the gain-table cache (fsw/gain_cache.py) of this run is a fresh temporary
    directory (shared by the run's xdist workers: its writes are atomic), set in os.environ so the
    subprocesses the tests start use it too."""
    from fsw.gain_cache import CACHE_DIR_ENV
    from proto.cache_dirs import JIT_CACHE_DIR_ENV, cache_root

    # The compiled kernels' cache is content-addressed (proto.cache_dirs.jit_source_key): the tests
    # share the user's, so that a session does not compile them again.
    os.environ.setdefault(JIT_CACHE_DIR_ENV, str(cache_root() / "jit"))
    previous = os.environ.get(CACHE_DIR_ENV)
    directory = run_shared_dir(tmp_path_factory) / "vfa-cache"
    directory.mkdir(exist_ok=True)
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
    return built_once(tmp_path_factory, "gain-table-9-11.json", lambda path: write_gain_table(build_gain_table(params),
                                                                                             path))


@pytest.fixture(scope="session")
def small_gain_table(small_gain_table_path):
    """The small table (9-11 deg), loaded: a verified default design on a narrower grid, for the unit tests
    that need a table but not the default one (which the fast lane does not build)."""
    from fsw.gain_table import load_gain_table

    return load_gain_table(small_gain_table_path)


@pytest.fixture(scope="session")
def small_points(small_gain_table):
    return list(small_gain_table.points)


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
def default_gain_table(tmp_path_factory, private_gain_table_cache):
    """The default design (8-14 deg every 0.5 deg), as `vfa-sitl run` gets it: from the run's gain-table
    cache, built there by the first worker that asks (the others wait for it under the run lock)."""
    from fsw.gain_cache import cached_gain_table

    with run_lock(tmp_path_factory, "default-gain-table"):
        return cached_gain_table(quiet=True)[1]


@pytest.fixture(scope="session")
def default_points(default_gain_table):
    return list(default_gain_table.points)
