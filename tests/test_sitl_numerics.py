"""sitl/numerics.py: the floating-point platform's fingerprint, which decides whether two flights are
compared bit for bit (the compose stage, tests/test_compose_up.py) or within a tolerance."""

from __future__ import annotations

import numpy as np

from sitl import numerics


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
