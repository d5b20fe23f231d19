"""Gain scheduling on measured eta (control-design.md, "Gain scheduling").

Every matrix of every table point, and the matrices of the exact discretization at the controller's
step, are stacked in one array (points x values); at run time one linear interpolation between the
two neighbouring points gives every gain at once. Linear interpolation is continuous in eta, so
scheduling is bumpless; outside the table the end point is held and the controller says so.

A point is a frozen dataclass whose fields are arrays (e.g. ``fsw.control.flight_controller.
ScheduledGains``); :meth:`GainSchedule.at` returns an instance of the same class whose fields are
views into the interpolated buffer.
"""

from __future__ import annotations

import bisect
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

EntryT = TypeVar("EntryT")


@dataclass(frozen=True)
class ScheduledValues(Generic[EntryT]):
    """The interpolated point (fields are views into one buffer) and where it was taken."""

    eta_rad: float
    in_envelope: bool
    values: EntryT


class GainSchedule(Generic[EntryT]):
    def __init__(self, etas_rad: np.ndarray, points: Sequence[EntryT]):
        etas = np.asarray(etas_rad, dtype=float)
        if etas.ndim != 1 or etas.size < 1 or not np.all(np.diff(etas) > 0):
            raise ValueError(f"schedule dihedrals must be strictly increasing, got {etas!r}")
        if len(points) != etas.size:
            raise ValueError(f"{len(points)} points for {etas.size} dihedrals")
        if not dataclasses.is_dataclass(points[0]):
            raise TypeError(f"schedule points must be dataclass instances, got {type(points[0]).__name__}")
        entry_type: Any = type(points[0])
        names = [f.name for f in dataclasses.fields(points[0])]
        self._shapes = {k: np.asarray(getattr(points[0], k)).shape for k in names}
        self._slices: dict[str, slice] = {}
        offset = 0
        for k in names:
            size = int(np.prod(self._shapes[k])) if self._shapes[k] else 1
            self._slices[k] = slice(offset, offset + size)
            offset += size
        table = np.empty((etas.size, offset))
        for i, point in enumerate(points):
            if type(point) is not entry_type:
                raise TypeError(f"point {i}: {type(point).__name__}, expected {entry_type.__name__}")
            for k in names:
                arr = np.asarray(getattr(point, k), dtype=float)
                if arr.shape != self._shapes[k]:
                    raise ValueError(f"point {i}: {k} has shape {arr.shape}, expected {self._shapes[k]}")
                table[i, self._slices[k]] = arr.ravel()
        self.etas_rad = etas
        self._etas_list = [float(e) for e in etas]
        self._table = table
        self._slopes = np.diff(table, axis=0) if etas.size > 1 else np.zeros((0, offset))
        self._buffer = np.empty(offset)
        self._views: EntryT = entry_type(**{k: self._buffer[s].reshape(self._shapes[k])
                                            for k, s in self._slices.items()})
        self._last_eta: float | None = None
        self._last_result: ScheduledValues[EntryT] | None = None

    @property
    def views(self) -> EntryT:
        """The point whose arrays every :meth:`at` call fills in place (build objects on them once)."""
        return self._views

    @property
    def names(self) -> list[str]:
        return list(self._slices)

    @property
    def table(self) -> np.ndarray:
        """The stacked table (points x values), read-only by contract: the compiled controller reads it."""
        return self._table

    @property
    def slopes(self) -> np.ndarray:
        """Differences of consecutive rows of :attr:`table` (what :meth:`at` interpolates with)."""
        return self._slopes

    def field_values(self, name: str) -> np.ndarray:
        """One field at every point, shape (points, *field shape)."""
        return self._table[:, self._slices[name]].reshape((-1, *self._shapes[name]))

    def at(self, eta_rad: float) -> ScheduledValues[EntryT]:
        """Interpolated values at ``eta_rad``; the returned arrays are reused by the next call (and
        not recomputed when eta has not changed)."""
        if eta_rad == self._last_eta and self._last_result is not None:
            return self._last_result
        etas = self._etas_list
        lo, hi = etas[0], etas[-1]
        in_env = lo <= eta_rad <= hi
        e = min(max(eta_rad, lo), hi)
        if len(etas) == 1:
            self._buffer[:] = self._table[0]
        else:
            i = min(max(bisect.bisect_right(etas, e) - 1, 0), len(etas) - 2)
            w = (e - etas[i]) / (etas[i + 1] - etas[i])
            np.multiply(self._slopes[i], w, out=self._buffer)   # table[i] + w (table[i+1] - table[i])
            self._buffer += self._table[i]
        self._last_eta = eta_rad
        self._last_result = ScheduledValues(float(e), bool(in_env), self._views)
        return self._last_result
