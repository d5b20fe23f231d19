"""sitl/analysis/numerics.py: the floating-point platform's fingerprint, which decides whether two flights are
compared bit for bit (the compose stage, tests/test_compose_up.py) or within a tolerance."""

from __future__ import annotations

import numpy as np

from sitl.analysis import numerics


def test_the_fingerprint_is_repeatable_and_names_the_blas_environment(monkeypatch):
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    first, second = numerics.fingerprint(), numerics.fingerprint()
    assert first == second and len(first["digest"]) == 64
    assert first["environment"]["OPENBLAS_CORETYPE"] == "Haswell"
    assert "OMP_NUM_THREADS" not in first["environment"] and first["numpy"] == np.__version__


def test_a_last_bit_difference_changes_the_digest(monkeypatch):
    """A kernel that rounds one result differently (here: one ulp in one product) is another platform."""
    reference = numerics.fingerprint()["digest"]
    original = numerics._operations

    def one_ulp_off() -> list[np.ndarray]:
        results = original()
        results[0] = results[0].copy()
        results[0][0, 0] = np.nextafter(results[0][0, 0], np.inf)
        return results

    monkeypatch.setattr(numerics, "_operations", one_ulp_off)
    assert numerics.fingerprint()["digest"] != reference


def test_flights_compare_bit_for_bit_or_within_the_cross_platform_tolerance():
    """The compose stage's comparison (tests/test_compose_up.py): a last-bit difference fails bit for bit
    and passes within the tolerance; a real difference fails both, naming the time and the value."""
    host = {10_000 * k: (1.0 + 0.01 * k, -0.5, 0.0) for k in range(100)}
    last_bit = {t: (np.nextafter(v[0], np.inf), *v[1:]) for t, v in host.items()}
    assert numerics.flight_differences(host, dict(host), bit_for_bit=True) is None
    assert "100 of 100 samples differ bit for bit, first at 0 us" in numerics.flight_differences(host, last_bit, True)
    assert numerics.flight_differences(host, last_bit, bit_for_bit=False) is None
    real = {**host, 500_000: (host[500_000][0], -0.5 + 1e-6, 0.0)}
    message = numerics.flight_differences(host, real, bit_for_bit=False)
    assert message is not None and "at 500000 us (value 1)" in message, message
    assert numerics.flight_differences(host, {1: (0.0, 0.0, 0.0)}, True) == "no simulation time in common"
