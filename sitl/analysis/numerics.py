"""The floating-point platform a flight is computed on, as a fingerprint (project issue 24, item 7).

Two machines (or a host and a container on it) fly the same lockstep scenario bit for bit only when
their numerical libraries compute the same last bits. OpenBLAS, under numpy and scipy, picks its
kernels by CPU detection unless ``OPENBLAS_CORETYPE`` names them, and different kernels round
differently: measured on an AMD EPYC host whose environment sets ``OPENBLAS_CORETYPE=Haswell``, the
container without it computed another trim in the last bits, and the flight differed by up to
1.1e-13 ft/s^2 in A_z. :func:`fingerprint` runs the operations the trim and the design use (matrix
products, ``solve``, eigenvalues, the matrix exponential) on fixed inputs and hashes the bits of the
results, with the versions and the environment variables that choose the kernels. Equal
fingerprints: compare flights bit for bit; different ones: only within a stated tolerance.

    python -m sitl.analysis.numerics [--json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: The environment variables that choose OpenBLAS's kernels or threads (passed through by
#: docker-compose.yml's ``x-numerics``).
BLAS_ENVIRONMENT = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
_SEED = 20261221
_SIZE = 9   # the aircraft state's size (proto.aircraft_state)


def _operations() -> list[np.ndarray]:
    import scipy.linalg

    rng = np.random.default_rng(_SEED)
    a = rng.standard_normal((_SIZE, _SIZE))
    b = rng.standard_normal((_SIZE, 2))
    big = rng.standard_normal((64, 64))
    return [a @ a, big @ big, np.linalg.solve(a, b), np.sort_complex(np.linalg.eigvals(a)),
            scipy.linalg.expm(0.1 * a), np.linalg.lstsq(a[:, :4], b, rcond=None)[0]]


def fingerprint() -> dict[str, Any]:
    """{"digest": sha256 of the results' bits (hex), "numpy", "scipy", "machine", "environment"}."""
    import scipy

    digest = hashlib.sha256()
    for result in _operations():
        digest.update(np.ascontiguousarray(result).tobytes())
    return {"digest": digest.hexdigest(), "numpy": np.__version__, "scipy": scipy.__version__,
            "machine": platform.machine(),
            "environment": {name: os.environ[name] for name in BLAS_ENVIRONMENT if name in os.environ}}


#: Where two platforms' fingerprints differ, flights are compared within this, relative to each signal's
#: largest value over the run: 10,000 times the last-bit difference measured between such platforms
#: (1.1e-13 ft/s^2 in A_z, issue 24), 1e-9 of a signal's range, far below anything a flight shows.
CROSS_PLATFORM_RELATIVE = 1e-9


def flight_differences(reference: Mapping[int, Sequence[float]], other: Mapping[int, Sequence[float]],
                       bit_for_bit: bool, relative: float = CROSS_PLATFORM_RELATIVE) -> str | None:
    """Two flights' samples (simulation time in us -> the sample's values), compared at the times both
    have: bit for bit, or within ``relative`` of each value's largest magnitude over the run. None when
    they agree, else what differs (a sentence)."""
    common = sorted(set(reference) & set(other))
    if not common:
        return "no simulation time in common"
    if bit_for_bit:
        different = [t for t in common if tuple(reference[t]) != tuple(other[t])]
        if different:
            return f"{len(different)} of {len(common)} samples differ bit for bit, first at {different[0]} us"
        return None
    a = np.array([reference[t] for t in common], dtype=float)
    b = np.array([other[t] for t in common], dtype=float)
    scale = np.maximum(np.max(np.abs(a), axis=0), 1e-300)
    worst = np.abs(a - b) / scale
    if float(np.max(worst)) > relative:
        row, column = np.unravel_index(int(np.argmax(worst)), worst.shape)
        return (f"relative difference {float(worst[row, column]):.3e} > {relative:g} at {common[row]} us "
                f"(value {column})")
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.analysis.numerics", description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print the fingerprint as JSON")
    args = parser.parse_args(argv)
    result = fingerprint()
    if args.json:
        print(json.dumps(result))
    else:
        env = ", ".join(f"{k}={v}" for k, v in result["environment"].items()) or "no BLAS variables set"
        print(f"numerics fingerprint {result['digest'][:16]} (numpy {result['numpy']}, scipy {result['scipy']}, "
              f"{result['machine']}; {env})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
