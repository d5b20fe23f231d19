"""Gain table: the design over a dihedral grid, its versioned file, and a validating loader.

Build (control-design.md "Gain scheduling"): at each eta on the grid, trim and linearize the
simulator model, assemble the design model, run the relative-degree-two design (`rd2`) and the
relative-degree-one design (`rd1`), choose epsilon by the policy of `DesignParams`, certify
every point (Lemma 1; a failure stops the build) and compute the baseline margins.

File (JSON, `FORMAT_VERSION`):

    {"format_version": ..., "params": {...}, "points": [...],
     "provenance": {"design_params", "model_params", "flight_condition", "software",
                    "content_sha256"},
     "build_info": {"created_utc", "build_seconds"}}

`content_sha256` is the sha256 of the canonical JSON (sorted keys, no whitespace, shortest
round-trip floats) of {"format_version", "params", "points", "provenance" without the hash};
build_info is not hashed, so two builds with the same inputs have the same hash.

Per point, in the design-model coordinates the controller uses (x = [x_p, u_p, w], u_bl = -K x_m):
A, B1, B2, Bz, C (scaled y), Cz, Dz, Bs1, Bbar (= Bbar2^1), S, S2, Rinv, L, K, P_kyp,
a1_1, a1_0, tau_nominal_s, y_scale (y = y_scale * [q, w_eta, w_Az]), trim_state (7,),
trim_input (5,), zeros (squared-up), zeros_Bbar, crm_poles (eig(A - L C)), epsilon,
epsilon_min (on the chosen basis), epsilon_min_nominal, epsilon_min_seed_uncertainty, spr_margin,
baseline_margins, lemma1_seed_uncertainty (SPR of {A* - L*C, Bbar*, SC} at the seed's uncertainty
for each true actuator tau), and "rd1" with the 8-state design.
Complex vectors are stored as [[re, im], ...].
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fsw.design.design_model import (
    DESIGN_STATE_NAMES,
    MEASURED_OUTPUT_NAMES,
    TRACKED_OUTPUT_NAMES,
    vfa_design_model,
)
from fsw.design.errors import DesignCheckError
from fsw.design.margins import baseline_margins
from fsw.design.parameters import BS1_VARIANTS, DesignParams
from fsw.design.rd1 import Rd1Design, finalize_rd1, prepare_rd1
from fsw.design.rd2 import Rd2Design, finalize_rd2, prepare_rd2
from fsw.design.spr import verify_kyp_matrix
from fsw.design.statespace import input_relative_degrees
from fsw.design.transient import choose_min_transient_epsilon
from fsw.design.uncertainty import seed_lemma_one_cases

FORMAT_VERSION = "vfa-gain-table/1"

# Dimensions of the VFA design (control-design.md "Design model").
N_RD2, N_RD1, M_INPUTS, P_OUTPUTS, R_TRACKED = 10, 8, 2, 3, 2
N_PLANT_STATE, N_PLANT_INPUT = 7, 5


class GainTableError(ValueError):
    """A gain-table file is malformed; the message names the offending field."""


# (json key, attribute, kind, shape); kind in matrix | vector | complex | scalar
_RD2_FIELDS: tuple[tuple[str, str, str, tuple[int, ...] | None], ...] = (
    ("eta_deg", "eta_deg", "scalar", None),
    ("trim_state", "trim_state", "vector", (N_PLANT_STATE,)),
    ("trim_input", "trim_input", "vector", (N_PLANT_INPUT,)),
    ("y_scale", "y_scale", "vector", (P_OUTPUTS,)),
    ("A", "a", "matrix", (N_RD2, N_RD2)),
    ("B1", "b1", "matrix", (N_RD2, M_INPUTS)),
    ("B2", "b2", "matrix", (N_RD2, M_INPUTS)),
    ("Bz", "bz", "matrix", (N_RD2, R_TRACKED)),
    ("C", "c", "matrix", (P_OUTPUTS, N_RD2)),
    ("Cz", "cz", "matrix", (R_TRACKED, N_RD2)),
    ("Dz", "dz", "matrix", (R_TRACKED, M_INPUTS)),
    ("Bs1", "bs1", "matrix", (N_RD2, P_OUTPUTS - M_INPUTS)),
    ("Bbar", "bbar", "matrix", (N_RD2, P_OUTPUTS)),
    ("S", "s", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("S2", "s2", "matrix", (M_INPUTS, P_OUTPUTS)),
    ("Rinv", "rinv", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("L", "l_gain", "matrix", (N_RD2, P_OUTPUTS)),
    ("K", "k", "matrix", (M_INPUTS, N_RD2)),
    ("P_kyp", "p_kyp", "matrix", (N_RD2, N_RD2)),
    ("zeros", "zeros", "complex", None),   # n - sum r_i: 4 (filtered variant) or 5 (relative-degree-one)
    ("zeros_Bbar", "zeros_bbar", "complex", (N_RD2 - P_OUTPUTS,)),
    ("crm_poles", "crm_poles", "complex", (N_RD2,)),
    ("epsilon", "epsilon", "scalar", None),
    ("epsilon_min", "epsilon_min", "scalar", None),
    ("epsilon_min_nominal", "epsilon_min_nominal", "scalar", None),
    ("epsilon_min_seed_uncertainty", "epsilon_min_seed_uncertainty", "scalar", None),
    ("spr_margin", "spr_margin", "scalar", None),
    ("a1_1", "a1_1", "scalar", None),
    ("a1_0", "a1_0", "scalar", None),
    ("tau_nominal_s", "tau_nominal_s", "scalar", None),
)
_RD1_FIELDS: tuple[tuple[str, str, str, tuple[int, ...] | None], ...] = (
    ("A", "a", "matrix", (N_RD1, N_RD1)),
    ("B", "b", "matrix", (N_RD1, M_INPUTS)),
    ("Bs", "bs", "matrix", (N_RD1, P_OUTPUTS - M_INPUTS)),
    ("Bbar", "bbar", "matrix", (N_RD1, P_OUTPUTS)),
    ("Bz", "bz", "matrix", (N_RD1, R_TRACKED)),
    ("C", "c", "matrix", (P_OUTPUTS, N_RD1)),
    ("Cz", "cz", "matrix", (R_TRACKED, N_RD1)),
    ("Dz", "dz", "matrix", (R_TRACKED, M_INPUTS)),
    ("S", "s", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("S_m", "s_m", "matrix", (M_INPUTS, P_OUTPUTS)),
    ("Rinv", "rinv", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("L", "l_gain", "matrix", (N_RD1, P_OUTPUTS)),
    ("K", "k", "matrix", (M_INPUTS, N_RD1)),
    ("P_kyp", "p_kyp", "matrix", (N_RD1, N_RD1)),
    ("zeros", "zeros", "complex", (N_RD1 - P_OUTPUTS,)),
    ("crm_poles", "crm_poles", "complex", (N_RD1,)),
    ("epsilon", "epsilon", "scalar", None),
    ("epsilon_min", "epsilon_min", "scalar", None),
    ("spr_margin", "spr_margin", "scalar", None),
)


def _frozen(array: np.ndarray) -> np.ndarray:
    out = np.array(array, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Rd1Gains:
    """Relative-degree-one controller data at one point (x = [x_p, w], z = Cz x + Dz u)."""

    a: np.ndarray
    b: np.ndarray
    bs: np.ndarray
    bbar: np.ndarray
    bz: np.ndarray
    c: np.ndarray
    cz: np.ndarray
    dz: np.ndarray
    s: np.ndarray
    s_m: np.ndarray
    rinv: np.ndarray
    l_gain: np.ndarray
    k: np.ndarray
    p_kyp: np.ndarray
    zeros: np.ndarray
    crm_poles: np.ndarray
    epsilon: float
    epsilon_min: float
    spr_margin: float


@dataclass(frozen=True)
class GainPoint:
    """Relative-degree-two controller data at one trim (the runtime's view of a table point).

    Design-model coordinates x = [V, alpha, theta, q, eta, eta_dot, u_ao, u_ec, w_eta, w_Az]
    (deviations from the trim), y = y_scale * [q, w_eta, w_Az], z = Cz x, u_bl = -K x_m.
    """

    eta_deg: float
    trim_state: np.ndarray
    trim_input: np.ndarray
    y_scale: np.ndarray
    a: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    bz: np.ndarray
    c: np.ndarray
    cz: np.ndarray
    dz: np.ndarray
    bs1: np.ndarray
    bbar: np.ndarray
    s: np.ndarray
    s2: np.ndarray
    rinv: np.ndarray
    l_gain: np.ndarray
    k: np.ndarray
    p_kyp: np.ndarray
    zeros: np.ndarray
    zeros_bbar: np.ndarray
    crm_poles: np.ndarray
    epsilon: float
    epsilon_min: float
    epsilon_min_nominal: float
    epsilon_min_seed_uncertainty: float
    spr_margin: float
    a1_1: float
    a1_0: float
    tau_nominal_s: float
    rd1: Rd1Gains
    baseline_margins: dict[str, Any] = field(default_factory=dict)
    lemma1_seed_uncertainty: dict[str, Any] = field(default_factory=dict)

    @property
    def slowest_zero(self) -> complex:
        """Squared-up zero with the largest real part."""
        return complex(self.zeros[np.argmax(self.zeros.real)])

    @property
    def fastest_crm_pole(self) -> complex:
        """eig(A - L C) with the most negative real part."""
        return complex(self.crm_poles[np.argmin(self.crm_poles.real)])


@dataclass(frozen=True)
class GainTable:
    """A validated gain table: points sorted by eta, and the document they came from."""

    format_version: str
    params: dict[str, Any]
    provenance: dict[str, Any]
    build_info: dict[str, Any]
    points: tuple[GainPoint, ...]

    @property
    def eta_grid_deg(self) -> np.ndarray:
        return np.array([p.eta_deg for p in self.points])

    @property
    def content_sha256(self) -> str:
        return str(self.provenance["content_sha256"])

    def point_at(self, eta_deg: float, tol_deg: float = 1e-9) -> GainPoint:
        """The grid point at `eta_deg` (exact grid value; interpolation is the runtime's job)."""
        for point in self.points:
            if abs(point.eta_deg - eta_deg) <= tol_deg:
                return point
        raise GainTableError(f"no gain-table point at eta = {eta_deg} deg (grid {self.eta_grid_deg.tolist()})")


# ---------------------------------------------------------------- serialization

def _encode(kind: str, value: Any) -> Any:
    if kind == "scalar":
        return float(value)
    if kind == "complex":
        arr = np.asarray(value, dtype=complex).ravel()
        return [[float(z.real), float(z.imag)] for z in arr]
    return np.asarray(value, dtype=float).tolist()


def _point_to_json(point: GainPoint) -> dict[str, Any]:
    data = {key: _encode(kind, getattr(point, attr)) for key, attr, kind, _ in _RD2_FIELDS}
    data["rd1"] = {key: _encode(kind, getattr(point.rd1, attr)) for key, attr, kind, _ in _RD1_FIELDS}
    data["baseline_margins"] = point.baseline_margins
    data["lemma1_seed_uncertainty"] = point.lemma1_seed_uncertainty
    return data


def canonical_json(payload: Any) -> str:
    """Canonical serialization hashed by the table: sorted keys, no whitespace, no NaN."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def _hashed_payload(document: dict[str, Any]) -> dict[str, Any]:
    provenance = {k: v for k, v in document["provenance"].items() if k != "content_sha256"}
    return {"format_version": document["format_version"], "params": document["params"],
            "points": document["points"], "provenance": provenance}


def content_hash(document: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of the hashed part of a gain-table document."""
    return hashlib.sha256(canonical_json(_hashed_payload(document)).encode("ascii")).hexdigest()


def table_to_document(table: GainTable) -> dict[str, Any]:
    """The JSON document of a table (hash recomputed)."""
    document = {
        "format_version": table.format_version,
        "params": table.params,
        "points": [_point_to_json(p) for p in table.points],
        "provenance": {k: v for k, v in table.provenance.items() if k != "content_sha256"},
        "build_info": table.build_info,
    }
    document["provenance"]["content_sha256"] = content_hash(document)
    return document


def write_gain_table(table: GainTable, path: str | Path) -> str:
    """Write the table as JSON; returns the content hash."""
    document = table_to_document(table)
    Path(path).write_text(json.dumps(document, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return str(document["provenance"]["content_sha256"])


# ---------------------------------------------------------------- loading and validation

def _decode(where: str, kind: str, shape: tuple[int, ...] | None, value: Any) -> Any:
    if kind == "scalar":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise GainTableError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GainTableError(f"{where}: not a numeric array ({exc})") from exc
    if kind == "complex":
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise GainTableError(f"{where}: expected a list of [re, im] pairs, got shape {arr.shape}")
        if shape is not None and arr.shape[0] != shape[0]:
            raise GainTableError(f"{where}: expected {shape[0]} complex values, got {arr.shape[0]}")
        if not np.all(np.isfinite(arr)):
            raise GainTableError(f"{where}: contains non-finite values")
        return _frozen(arr[:, 0] + 1j * arr[:, 1])
    if shape is not None and arr.shape != shape:
        raise GainTableError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GainTableError(f"{where}: contains non-finite values")
    return _frozen(arr)


def _require(mapping: Any, key: str, where: str) -> Any:
    if not isinstance(mapping, dict):
        raise GainTableError(f"{where}: expected an object, got {type(mapping).__name__}")
    if key not in mapping:
        raise GainTableError(f"{where}.{key}: missing field")
    return mapping[key]


def _point_from_json(data: Any, where: str) -> GainPoint:
    values = {attr: _decode(f"{where}.{key}", kind, shape, _require(data, key, where))
              for key, attr, kind, shape in _RD2_FIELDS}
    rd1_data = _require(data, "rd1", where)
    rd1_values = {attr: _decode(f"{where}.rd1.{key}", kind, shape, _require(rd1_data, key, f"{where}.rd1"))
                  for key, attr, kind, shape in _RD1_FIELDS}
    objects = {}
    for key in ("baseline_margins", "lemma1_seed_uncertainty"):
        objects[key] = _require(data, key, where)
        if not isinstance(objects[key], dict):
            raise GainTableError(f"{where}.{key}: expected an object")
    return GainPoint(**values, rd1=Rd1Gains(**rd1_values), **objects)


def _check_bs1_variant(point: GainPoint, variant: str, where: str) -> None:
    """The stored B_s1 and Bbar are those of `variant` (control-design.md "Squaring-up"):
    relative degrees of [B2, Bs1] ((2, 2, 1) or (2, 2, 2)), Bbar = [B2^1, Bs1] or
    (a1^1 A + a1^0 I)[B2, Bs1], and n - sum r_i squared-up zeros (raises `GainTableError`)."""
    m = point.b2.shape[1]
    n, p = point.bbar.shape
    b_sq = np.hstack([point.b2, point.bs1])
    rd = input_relative_degrees(point.a, b_sq, point.c)
    filtered_columns = p if variant == "filtered-relative-degree-two" else m
    expected_rd = (2,) * filtered_columns + (1,) * (p - filtered_columns)
    if rd.degrees != expected_rd:
        raise GainTableError(f"{where}.Bs1: [B2, Bs1] has input relative degrees {rd.degrees}, the {variant} "
                             f"variant needs {expected_rd}")
    filtered = (point.a1_1 * point.a + point.a1_0 * np.eye(n)) @ b_sq[:, :filtered_columns]
    expected_bbar = np.hstack([filtered, b_sq[:, filtered_columns:]])
    if np.linalg.norm(point.bbar - expected_bbar) > 1e-9 * np.linalg.norm(expected_bbar):
        raise GainTableError(f"{where}.Bbar: not the Bbar2^1 of the {variant} variant built from B2, Bs1, A, a1")
    if point.zeros.size != n - sum(expected_rd):
        raise GainTableError(f"{where}.zeros: expected {n - sum(expected_rd)} squared-up zeros (n - sum r_i), "
                             f"got {point.zeros.size}")


def validate_document(document: Any, source: str = "gain table", verify_certificates: bool = True) -> GainTable:
    """Validate a parsed gain-table document and return the `GainTable` (raises `GainTableError`)."""
    if not isinstance(document, dict):
        raise GainTableError(f"{source}: top level must be a JSON object")
    version = _require(document, "format_version", source)
    if version != FORMAT_VERSION:
        raise GainTableError(f"{source}.format_version: expected {FORMAT_VERSION!r}, got {version!r}")
    params = _require(document, "params", source)
    provenance = _require(document, "provenance", source)
    points_data = _require(document, "points", source)
    stored_hash = _require(provenance, "content_sha256", f"{source}.provenance")
    for key in ("design_params", "model_params"):
        _require(provenance, key, f"{source}.provenance")
    try:
        actual_hash = content_hash(document)
    except (TypeError, ValueError) as exc:
        raise GainTableError(f"{source}: cannot serialize for hashing ({exc})") from exc
    if stored_hash != actual_hash:
        raise GainTableError(
            f"{source}.provenance.content_sha256: stored {stored_hash!r} does not match the content "
            f"({actual_hash!r}); the file was modified or corrupted"
        )
    if not isinstance(points_data, list) or not points_data:
        raise GainTableError(f"{source}.points: expected a non-empty list")
    points = tuple(_point_from_json(p, f"{source}.points[{i}]") for i, p in enumerate(points_data))
    etas = [p.eta_deg for p in points]
    if any(b <= a for a, b in zip(etas, etas[1:], strict=False)):
        raise GainTableError(f"{source}.points: eta_deg must be strictly increasing, got {etas}")
    grid = _require(params, "eta_grid_deg", f"{source}.params")
    if not isinstance(grid, list) or [float(g) for g in grid] != etas:
        raise GainTableError(f"{source}.params.eta_grid_deg: {grid} does not match the points' eta_deg {etas}")
    variant = _require(params, "bs1_variant", f"{source}.params")
    if variant not in BS1_VARIANTS:
        raise GainTableError(f"{source}.params.bs1_variant: expected one of {BS1_VARIANTS}, got {variant!r}")
    design_variant = provenance["design_params"].get("bs1_variant", variant) \
        if isinstance(provenance["design_params"], dict) else variant
    if design_variant != variant:
        raise GainTableError(f"{source}.provenance.design_params.bs1_variant {design_variant!r} differs from "
                             f"params.bs1_variant {variant!r}")
    for i, p in enumerate(points):
        _check_bs1_variant(p, variant, f"{source}.points[{i}]")
    for key in ("a1_1", "a1_0"):
        value = _require(params, key, f"{source}.params")
        for i, p in enumerate(points):
            if getattr(p, key) != value:
                raise GainTableError(f"{source}.points[{i}].{key}: {getattr(p, key)} differs from params {value}")
    if verify_certificates:
        for i, p in enumerate(points):
            try:
                verify_kyp_matrix(p.a, p.bbar, p.c, p.s, p.l_gain, p.p_kyp, f"{source}.points[{i}].P_kyp")
                verify_kyp_matrix(p.rd1.a, p.rd1.bbar, p.rd1.c, p.rd1.s, p.rd1.l_gain, p.rd1.p_kyp,
                                  f"{source}.points[{i}].rd1.P_kyp")
            except DesignCheckError as exc:
                raise GainTableError(str(exc)) from exc
    return GainTable(format_version=version, params=params, provenance=provenance,
                     build_info=document.get("build_info", {}), points=points)


def load_gain_table(path: str | Path, verify_certificates: bool = True) -> GainTable:
    """Load and validate a gain-table file: version, content hash, every field's shape, finiteness,
    and (by default) each point's stored KYP certificate. Refuses a bad file with `GainTableError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise GainTableError(f"gain table {path}: cannot read ({exc})") from exc
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GainTableError(f"gain table {path}: not valid JSON ({exc})") from exc
    return validate_document(document, source=str(path), verify_certificates=verify_certificates)


# ---------------------------------------------------------------- build

def _rd1_gains(design: Rd1Design) -> Rd1Gains:
    st = design.structure
    return Rd1Gains(
        a=_frozen(st.model.a), b=_frozen(st.model.b), bs=_frozen(st.squaring.b_s), bbar=_frozen(st.bbar),
        bz=_frozen(st.model.bz), c=_frozen(st.model.c), cz=_frozen(st.model.cz), dz=_frozen(st.model.dz),
        s=_frozen(st.s), s_m=_frozen(design.s_m), rinv=_frozen(design.rinv), l_gain=_frozen(design.l_gain),
        k=_frozen(st.baseline.k), p_kyp=_frozen(design.certificate.p_matrix), zeros=_frozen(st.squaring.zeros),
        crm_poles=_frozen(np.sort_complex(design.certificate.crm_poles)), epsilon=design.epsilon,
        epsilon_min=st.epsilon_min, spr_margin=design.certificate.spr_margin,
    )


def _gain_point(eta_deg: float, trim_state: np.ndarray, trim_input: np.ndarray, rd2: Rd2Design,
                rd1: Rd1Design) -> GainPoint:
    st = rd2.structure
    mdl = st.model
    point = GainPoint(
        eta_deg=float(eta_deg), trim_state=_frozen(trim_state), trim_input=_frozen(trim_input),
        y_scale=_frozen(mdl.y_scale), a=_frozen(mdl.a), b1=_frozen(mdl.b1), b2=_frozen(mdl.b2), bz=_frozen(mdl.bz),
        c=_frozen(mdl.c), cz=_frozen(mdl.cz), dz=_frozen(mdl.dz), bs1=_frozen(st.squaring.b_s),
        bbar=_frozen(st.bbar), s=_frozen(st.s), s2=_frozen(rd2.s2), rinv=_frozen(rd2.rinv),
        l_gain=_frozen(rd2.l_gain), k=_frozen(st.baseline.k), p_kyp=_frozen(rd2.certificate.p_matrix),
        zeros=_frozen(st.squaring.zeros), zeros_bbar=_frozen(st.zeros_bbar),
        crm_poles=_frozen(np.sort_complex(rd2.certificate.crm_poles)), epsilon=rd2.epsilon,
        epsilon_min=st.epsilon_min, epsilon_min_nominal=st.epsilon_min_nominal,
        epsilon_min_seed_uncertainty=float(st.epsilon_min_uncertain), spr_margin=rd2.certificate.spr_margin,
        a1_1=st.params.a1_1,
        a1_0=st.params.a1_0, tau_nominal_s=mdl.tau_nominal, rd1=_rd1_gains(rd1),
        lemma1_seed_uncertainty=rd2.lemma_one_results,
    )
    margins = baseline_margins(point)
    return GainPoint(**{**point.__dict__, "baseline_margins": margins.summary()})


def choose_epsilons(epsilon_mins: list[float], params: DesignParams) -> list[float]:
    """Epsilon per point by the policy of `DesignParams` (see `spr` and docs/design.md)."""
    if params.epsilon_policy == "fixed":
        return [float(params.epsilon_fixed)] * len(epsilon_mins)  # type: ignore[arg-type]
    if params.epsilon_policy == "per_point":
        return [params.epsilon_margin * e for e in epsilon_mins]
    uniform = params.epsilon_margin * max(epsilon_mins)
    return [uniform] * len(epsilon_mins)


def build_gain_table(params: DesignParams | None = None, airframe: Any | None = None,
                     progress: Callable[[str], None] | None = None) -> GainTable:
    """Design every grid point; any failed check raises `DesignCheckError` naming the point."""
    from simulator.params import load_params
    from simulator.trim import linearize, trim

    params = params or DesignParams()
    airframe = airframe or load_params()
    started = time.perf_counter()
    prepared = []
    for eta in params.eta_grid_deg():
        try:
            trim_point = trim(eta, speed_ft_s=params.speed_ft_s, altitude_ft=params.altitude_ft,
                              alpha_deg=params.alpha_deg, params=airframe)
            lin = linearize(trim_point)
            model = vfa_design_model(lin.A, lin.B, lin.C_az, lin.D_az, trim_point.speed_ft_s,
                                     params.tau_nominal_s, params.scale_az_by_speed)
            cases = seed_lemma_one_cases(model.n_p, model.m, model.cz.shape[0], params.lemma1_tau_cases_s,
                                         params.lemma1_theta_scale, params.tau_nominal_s)
            rd2 = prepare_rd2(model, params, cases, name=f"eta = {eta:g} deg rd2")
            rd1 = prepare_rd1(model, params, name=f"eta = {eta:g} deg rd1")
        except (DesignCheckError, ValueError) as exc:
            raise DesignCheckError(f"gain table point eta = {eta:g} deg: {exc}") from exc
        prepared.append((eta, trim_point, rd2, rd1))
        if progress:
            progress(f"eta = {eta:5.2f} deg: rd2 epsilon_min = {rd2.epsilon_min:.4g}, "
                     f"rd1 epsilon_min = {rd1.epsilon_min:.4g}")
    selection = None
    if params.epsilon_policy == "min_transient":
        def finalize(structure, epsilon: float, index: int) -> Rd2Design:
            eta = prepared[index][0]
            try:
                return finalize_rd2(structure, epsilon, name=f"eta = {eta:g} deg rd2")
            except DesignCheckError as exc:
                raise DesignCheckError(f"gain table point eta = {eta:g} deg: {exc}") from exc

        selection = choose_min_transient_epsilon([p[2] for p in prepared], params, finalize)
        eps_rd2 = [selection.epsilon] * len(prepared)
        rd2_designs = list(selection.designs)
        # the rd1 comparison design has no such measure here: it keeps the "uniform" rule
        eps_rd1 = choose_epsilons([p[3].epsilon_min for p in prepared], replace(params, epsilon_policy="uniform"))
    else:
        eps_rd2 = choose_epsilons([p[2].epsilon_min for p in prepared], params)
        eps_rd1 = choose_epsilons([p[3].epsilon_min for p in prepared], params)
        rd2_designs = [None] * len(prepared)
    points = []
    for (eta, trim_point, rd2_structure, rd1_structure), e2, e1, rd2_design in zip(
            prepared, eps_rd2, eps_rd1, rd2_designs, strict=True):
        try:
            rd2 = rd2_design or finalize_rd2(rd2_structure, e2, name=f"eta = {eta:g} deg rd2")
            rd1 = finalize_rd1(rd1_structure, e1, name=f"eta = {eta:g} deg rd1")
            points.append(_gain_point(eta, trim_point.state, trim_point.input, rd2, rd1))
        except DesignCheckError as exc:
            raise DesignCheckError(f"gain table point eta = {eta:g} deg: {exc}") from exc
    elapsed = time.perf_counter() - started
    uniform = params.epsilon_policy != "per_point"
    table_params = {
        "a1_1": params.a1_1, "a1_0": params.a1_0, "tau_nominal_s": params.tau_nominal_s,
        "epsilon": eps_rd2[0] if uniform else None, "epsilon_rd1": eps_rd1[0] if uniform else None,
        "epsilon_policy": params.epsilon_policy, "epsilon_margin": params.epsilon_margin,
        "epsilon_basis": params.epsilon_basis,
        "s_choice": params.s_choice, "bs1_variant": params.bs1_variant,
        "lemma1_theta_scale": params.lemma1_theta_scale, "lemma1_tau_cases_s": list(params.lemma1_tau_cases_s),
        "epsilon_selection": None if selection is None else {
            **selection.summary(),
            "per_point": [{"eta_deg": eta, **measure.summary()}
                          for (eta, *_), measure in zip(prepared, selection.per_point, strict=True)],
        },
        "zero_margin": params.zero_margin, "lambda_max": params.lambda_max, "psi_max": params.psi_max,
        "design_state_names": list(DESIGN_STATE_NAMES), "measured_output_names": list(MEASURED_OUTPUT_NAMES),
        "tracked_output_names": list(TRACKED_OUTPUT_NAMES),
        "y_scaling": "y = y_scale * [q, w_eta, w_Az]; y_scale = [1, 1, 1/V0]" if params.scale_az_by_speed
        else "y = [q, w_eta, w_Az] (unscaled)",
        "eta_grid_deg": params.eta_grid_deg(),
    }
    import scipy

    provenance = {
        "design_params": params.to_dict(),
        "model_params": airframe.to_dict(),
        "flight_condition": {"speed_ft_s": params.speed_ft_s, "altitude_ft": params.altitude_ft,
                             "alpha_deg": params.alpha_deg},
        "generator": "fsw.design.gain_table.build_gain_table",
        "software": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__},
    }
    build_info = {"created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                  "build_seconds": round(elapsed, 3)}
    table = GainTable(format_version=FORMAT_VERSION, params=table_params, provenance=provenance,
                      build_info=build_info, points=tuple(points))
    document = table_to_document(table)
    return GainTable(format_version=FORMAT_VERSION, params=table_params, provenance=document["provenance"],
                     build_info=build_info, points=tuple(points))
