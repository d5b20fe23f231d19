"""Airframe parameters of the 3-wing VFA (spec vfa-model.md, "Parameters (default airframe)").

Parameters live in a TOML data file (``default_airframe.toml`` beside this module); a user file
overrides any subset. Every value is validated: unknown sections or keys, non-numbers, NaN and
non-positive physical sizes are refused with a message that names the field and the value.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

from proto.toml_fields import TomlTable

DEFAULT_AIRFRAME_FILE = Path(__file__).with_name("default_airframe.toml")


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the field."""


@dataclass(frozen=True)
class AirframeParams:
    """Physical parameters, model units (ft, s, slug, lbf, rad)."""

    panel_weight_lbf: float
    ixx_per_panel_mass: float
    iyy_per_panel_mass: float
    izz_per_panel_mass: float
    panel_span_ft: float
    wing_chord_ft: float
    tail_area_ft2: float
    boom_length_ft: float
    cl_alpha: float
    cl_delta: float
    cm_0: float
    cm_delta: float
    cm_alpha: float
    cd_0: float
    kappa_d: float
    spring_ft_lbf_per_rad: float
    damper_ft_lbf_s_per_rad: float
    gravity_ft_s2: float

    # Derived quantities (vfa-model.md: m* = W*/g, S_w = s c_w, I* = k m*).
    @property
    def panel_mass_slug(self) -> float:
        return self.panel_weight_lbf / self.gravity_ft_s2

    @property
    def wing_area_ft2(self) -> float:
        return self.panel_span_ft * self.wing_chord_ft

    @property
    def ixx_slug_ft2(self) -> float:
        return self.ixx_per_panel_mass * self.panel_mass_slug

    @property
    def iyy_slug_ft2(self) -> float:
        return self.iyy_per_panel_mass * self.panel_mass_slug

    @property
    def izz_slug_ft2(self) -> float:
        return self.izz_per_panel_mass * self.panel_mass_slug

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


_SECTIONS: dict[str, tuple[str, ...]] = {
    "airframe": (
        "panel_weight_lbf", "ixx_per_panel_mass", "iyy_per_panel_mass", "izz_per_panel_mass",
        "panel_span_ft", "wing_chord_ft", "tail_area_ft2", "boom_length_ft",
    ),
    "aero": ("cl_alpha", "cl_delta", "cm_0", "cm_delta", "cm_alpha", "cd_0", "kappa_d"),
    "hinge": ("spring_ft_lbf_per_rad", "damper_ft_lbf_s_per_rad"),
    "environment": ("gravity_ft_s2",),
}

# Sizes that must be strictly positive for the model to mean anything.
_POSITIVE = {
    "panel_weight_lbf", "ixx_per_panel_mass", "iyy_per_panel_mass", "izz_per_panel_mass",
    "panel_span_ft", "wing_chord_ft", "tail_area_ft2", "boom_length_ft", "cl_alpha",
    "gravity_ft_s2",
}
_NON_NEGATIVE = {"cd_0", "kappa_d", "spring_ft_lbf_per_rad", "damper_ft_lbf_s_per_rad"}


def _flatten(table: dict, source: str) -> dict[str, float]:
    """The values of a decoded parameter file, by parameter name, read with proto.toml_fields (project issue
    26, item 8): unknown sections and parameters and non-numbers refused, naming ``source``; NaN and
    infinities pass here and :func:`validate_params` refuses them."""
    document = TomlTable(table, "", ParameterError)
    values: dict[str, float] = {}
    try:
        document.check_sections(_SECTIONS, "parameter")
        for section in document:
            entries = document.table(section)
            for key in entries:
                values[key] = entries.number(key, finite=False)
    except ParameterError as error:
        raise ParameterError(f"{source}: {error}") from None
    return values


def validate_params(params: AirframeParams) -> AirframeParams:
    """Refuse NaN/inf and physically meaningless values, naming the field."""
    for name, value in params.to_dict().items():
        if not math.isfinite(value):
            raise ParameterError(f"airframe parameter {name} must be finite, got {value!r}")
        if name in _POSITIVE and value <= 0.0:
            raise ParameterError(f"airframe parameter {name} must be > 0, got {value!r}")
        if name in _NON_NEGATIVE and value < 0.0:
            raise ParameterError(f"airframe parameter {name} must be >= 0, got {value!r}")
    return params


def params_from_mapping(overrides: dict | None = None, source: str = "parameters") -> AirframeParams:
    """Default airframe with ``overrides`` ({section: {key: value}}) applied and validated."""
    with DEFAULT_AIRFRAME_FILE.open("rb") as f:
        values = _flatten(tomllib.load(f), str(DEFAULT_AIRFRAME_FILE))
    if overrides:
        values.update(_flatten(overrides, source))
    return validate_params(AirframeParams(**values))


def load_params(path: str | Path | None = None) -> AirframeParams:
    """Load the default airframe, or a TOML file overriding any subset of it."""
    if path is None:
        return params_from_mapping(None)
    path = Path(path)
    try:
        with path.open("rb") as f:
            table = tomllib.load(f)
    except FileNotFoundError as exc:
        raise ParameterError(f"parameter file {path} does not exist") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"parameter file {path} is not valid TOML: {exc}") from exc
    return params_from_mapping(table, str(path))
