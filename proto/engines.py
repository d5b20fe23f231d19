"""How the numbers are computed: the one list of engines and the one default (project issue 26, item 6).

- ``"python"``: the reference, plain Python and numpy (``simulator.plant``, ``fsw.control.laws``);
- ``"compiled"``: the numba kernels (``simulator.kernels``, ``fsw.control.kernels``,
  ``sitl.run.compiled_loop``), held equal to the reference by the tests (tests/test_sitl_kernels.py,
  tests/test_control_rd1_kernel.py).

The same two names choose the plant's integration (``vfa-sim serve --engine``), the controller step
(``vfa-fsw run --engine``, ``ControllerConfig.engine``), the in-process loop (``vfa-sitl ... --engine``,
``run_inprocess``) and a campaign's engine. Every one of them defaults to :data:`DEFAULT_ENGINE`; the
reference is asked for by name. numba is a dependency (pyproject.toml), so there is no fallback for its
absence: what the compiled engine does not fly (the linear analysis plant, sensor latency) is named in
the run's summary (``engine_fallback``).
"""

from __future__ import annotations

ENGINES = ("python", "compiled")
DEFAULT_ENGINE = "compiled"
REFERENCE_ENGINE = "python"


def check_engine(engine: str, field: str = "engine") -> str:
    """``engine`` if it is one of :data:`ENGINES`, else ``ValueError`` naming ``field`` and the value."""
    if engine not in ENGINES:
        raise ValueError(f"{field} must be one of {ENGINES}, got {engine!r}")
    return engine
