"""The adaptation-parameter contract (project issue 23): the names and checks shared by the gain table
(which carries the designed values), the scenario's ``[adaptation]`` table, the campaign grid and the
flight software's ``--adaptation KEY=VALUE`` option (which override them).

Fields (spec control-design.md "Relative-degree-two adaptive controller"; seed eq. (35)):

- ``gamma_lambda``, ``gamma_psi``, ``gamma_m``: Gamma on the Lambda rows, on the Psi_1 and Psi_2 rows,
  and Gamma_m of the relative-degree-two law (35);
- ``rd1_gamma_lambda``, ``rd1_gamma_psi``: Gamma of the relative-degree-one law;
- ``lambda_max``, ``psi_max``: the projection balls (Assumptions 5-6);
- ``modification`` (MODIFICATIONS) with ``sigma``, ``sigma_lambda``, ``dead_zone``: the robustness
  modification, beyond the seed (fsw.control.laws.AdaptationConfig).

An override may also name ``gamma_scale``: a factor on all five Gammas, applied after any Gamma the
same override sets (a campaign axis: the sweep of docs/study/adaptation-sweep/).

This module only validates; :meth:`fsw.control.laws.AdaptationConfig.with_overrides` applies.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

#: The robustness modifications of the adaptive laws (fsw.control.laws.AdaptationConfig).
MODIFICATIONS: tuple[str, ...] = ("none", "sigma", "e-modification", "dead-zone")
#: The five adaptation gains of the two laws.
GAMMA_FIELDS: tuple[str, ...] = ("gamma_lambda", "gamma_psi", "gamma_m", "rd1_gamma_lambda", "rd1_gamma_psi")
#: Every field of the designed adaptation parameters (the gain table's ``params.adaptation``).
CONFIG_FIELDS: tuple[str, ...] = (*GAMMA_FIELDS, "lambda_max", "psi_max", "modification", "sigma", "dead_zone",
                                  "sigma_lambda")
#: What an override may set: any field, and the factor on the Gammas.
OVERRIDE_FIELDS: tuple[str, ...] = (*CONFIG_FIELDS, "gamma_scale")
#: Fields that may be 0 (no leakage on the Lambda rows); every other number must be > 0.
MAY_BE_ZERO: tuple[str, ...] = ("sigma_lambda",)
#: Bound on every number (a Gamma of 1e9 is a typo, not a design).
MAX_VALUE = 1e9


class AdaptationError(ValueError):
    """An adaptation parameter is invalid; the message names the field and the value."""


def check_value(name: str, value: Any, where: str = "adaptation") -> Any:
    """The value of one field, checked: ``modification`` one of MODIFICATIONS, every other a finite
    number in (0, MAX_VALUE] (``sigma_lambda`` also 0). Raises AdaptationError "where.name: why"."""
    if name not in OVERRIDE_FIELDS:
        raise AdaptationError(f"{where}: unknown field {name!r} (known: {', '.join(OVERRIDE_FIELDS)})")
    if name == "modification":
        if value not in MODIFICATIONS:
            raise AdaptationError(f"{where}.modification: must be one of {MODIFICATIONS}, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise AdaptationError(f"{where}.{name}: must be a number, got {value!r}")
    number = float(value)
    low_ok = number >= 0.0 if name in MAY_BE_ZERO else number > 0.0
    if not (math.isfinite(number) and low_ok and number <= MAX_VALUE):
        bound = ">= 0" if name in MAY_BE_ZERO else "> 0"
        raise AdaptationError(f"{where}.{name}: must be a finite number {bound} and <= {MAX_VALUE:g}, got {value!r}")
    return number


def parse_overrides(table: Mapping[str, Any] | Iterable[tuple[str, Any]],
                    where: str = "adaptation") -> tuple[tuple[str, Any], ...]:
    """A validated override as a sorted tuple of (field, value) pairs (hashable, one canonical order)."""
    items = table.items() if isinstance(table, Mapping) else list(table)
    seen: dict[str, Any] = {}
    for name, value in items:
        if name in seen:
            raise AdaptationError(f"{where}.{name}: given twice")
        seen[name] = check_value(name, value, where)
    return tuple(sorted(seen.items()))


def merge_overrides(base: Iterable[tuple[str, Any]], extra: Mapping[str, Any] | Iterable[tuple[str, Any]],
                    where: str = "adaptation") -> tuple[tuple[str, Any], ...]:
    """``base`` with the fields of ``extra`` set (a campaign or grid axis over a scenario's [adaptation])."""
    merged = dict(base)
    merged.update(extra.items() if isinstance(extra, Mapping) else extra)
    return parse_overrides(merged, where)


def override_to_args(override: Iterable[tuple[str, Any]]) -> list[str]:
    """``vfa-fsw run --adaptation KEY=VALUE`` arguments of an override (floats as repr: bit for bit)."""
    args: list[str] = []
    for name, value in override:
        args += ["--adaptation", f"{name}={value if isinstance(value, str) else repr(float(value))}"]
    return args


def parse_override_arg(text: str) -> tuple[str, Any]:
    """One ``KEY=VALUE`` of ``--adaptation``, checked (a number unless KEY is ``modification``)."""
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise AdaptationError(f"--adaptation: expected KEY=VALUE, got {text!r}")
    if name == "modification":
        return name, check_value(name, raw.strip(), "--adaptation")
    try:
        number = float(raw)
    except ValueError:
        raise AdaptationError(f"--adaptation {name}: expected a number, got {raw!r}") from None
    return name, check_value(name, number, "--adaptation")
