"""The gain-table contract: one table point (`GainPoint`), the versioned file, and its validating loader.

This is the runtime side of the table: the flight software loads a file with `load_gain_table`
and flies its `GainTable.points` directly. The offline builder (`fsw.design.gain_table`) produces
the same classes and writes them with `write_gain_table`.

A point is the trim (`eta_deg`, `trim_state`, `trim_input`), the output scaling `y_scale`, the
relative-degree-two design `rd2` and the relative-degree-one comparison design `rd1`
(:class:`fsw.control.laws.Rd2Gains`, :class:`fsw.control.laws.Rd1Gains`: the law fields and, after
them, the design record), the baseline margins and the Lemma 1 results at the seed's uncertainty.

File (JSON, `FORMAT_VERSION`):

    {"format_version": ..., "params": {...}, "points": [...],
     "provenance": {"design_params", "model_params", "flight_condition", "software",
                    "content_sha256"},
     "build_info": {"created_utc", "build_seconds"}}

`content_sha256` is the sha256 of the canonical JSON (sorted keys, no whitespace, shortest
round-trip floats) of {"format_version", "params", "points", "provenance" without the hash};
build_info is not hashed, so two builds with the same inputs have the same hash.

Per point, in the design-model coordinates the controller uses (x = [x_p, u_p, w], u_bl = -K x_m),
stored flat in the point object: eta_deg, trim_state (7,), trim_input (5,), y_scale
(y = y_scale * [q, w_eta, w_Az]) and the rd2 fields A, B1, B2, Bz, C (scaled y), Cz, Dz, Bs1,
Bbar (= Bbar2^1), S, S2, Rinv, L, K, P_kyp, zeros (squared-up), zeros_Bbar, crm_poles
(eig(A - L C)), epsilon, epsilon_min (on the chosen basis), epsilon_min_nominal,
epsilon_min_seed_uncertainty, spr_margin, a1_1, a1_0, tau_nominal_s; then baseline_margins,
lemma1_seed_uncertainty (SPR of {A* - L*C, Bbar*, SC} at the seed's uncertainty for each true
actuator tau), and "rd1" with the 8-state design. Complex vectors are stored as [[re, im], ...].

Table-wide, ``params.adaptation`` holds the designed adaptation parameters (every field of
:class:`fsw.control.laws.AdaptationConfig`: the Gammas of both laws, the modification and its gains,
the projection bounds; project issue 23) and ``params.adaptation_rule`` how they were derived
(fsw.design.adaptation_rates). The loader hands them to every point (``GainPoint.adaptation``), so
whoever flies the points flies the table's rates.

The loader checks the version, the content hash, every field's presence, shape and finiteness, the
adaptation parameters, the B_s1 variant's structure (control-design.md "Squaring-up") and, by default,
each point's stored KYP certificate (Lemma 1, `verify_kyp_matrix`); a bad file raises
`GainTableError` naming the field.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fsw.control.laws import AdaptationConfig, Rd1Gains, Rd2Gains

FORMAT_VERSION = "vfa-gain-table/2"   # /2: params.adaptation and params.adaptation_rule (project issue 23)
#: The fictitious-input forms of Lemma 3 a table may be built with (control-design.md "Squaring-up").
BS1_VARIANTS: tuple[str, ...] = ("relative-degree-one", "filtered-relative-degree-two")
#: Relative tolerance of the Markov-parameter test of the stored relative degrees: the design's
#: (fsw.design.statespace.DEFAULT_RANK_RTOL; the runtime does not import the design tools, a test
#: holds the two equal).
RELATIVE_DEGREE_RTOL = 1e-9

# Dimensions of the VFA design (control-design.md "Design model").
N_RD2, N_RD1, M_INPUTS, P_OUTPUTS, R_TRACKED = 10, 8, 2, 3, 2
N_PLANT_STATE, N_PLANT_INPUT = 7, 5


class GainTableError(ValueError):
    """A gain-table file is malformed; the message names the offending field."""


# (json key = attribute name, kind, shape); kind in matrix | vector | complex | scalar
FieldSpec = tuple[str, str, tuple[int, ...] | None]

#: Point fields of `GainPoint` itself (the trim and the output scaling).
POINT_FIELDS: tuple[FieldSpec, ...] = (
    ("eta_deg", "scalar", None),
    ("trim_state", "vector", (N_PLANT_STATE,)),
    ("trim_input", "vector", (N_PLANT_INPUT,)),
    ("y_scale", "vector", (P_OUTPUTS,)),
)
#: Fields of `GainPoint.rd2` (`Rd2Gains`), stored flat in the point object.
RD2_FIELDS: tuple[FieldSpec, ...] = (
    ("A", "matrix", (N_RD2, N_RD2)),
    ("B1", "matrix", (N_RD2, M_INPUTS)),
    ("B2", "matrix", (N_RD2, M_INPUTS)),
    ("Bz", "matrix", (N_RD2, R_TRACKED)),
    ("C", "matrix", (P_OUTPUTS, N_RD2)),
    ("Cz", "matrix", (R_TRACKED, N_RD2)),
    ("Dz", "matrix", (R_TRACKED, M_INPUTS)),
    ("Bs1", "matrix", (N_RD2, P_OUTPUTS - M_INPUTS)),
    ("Bbar", "matrix", (N_RD2, P_OUTPUTS)),
    ("S", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("S2", "matrix", (M_INPUTS, P_OUTPUTS)),
    ("Rinv", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("L", "matrix", (N_RD2, P_OUTPUTS)),
    ("K", "matrix", (M_INPUTS, N_RD2)),
    ("P_kyp", "matrix", (N_RD2, N_RD2)),
    ("zeros", "complex", None),   # n - sum r_i: 4 (filtered variant) or 5 (relative-degree-one)
    ("zeros_Bbar", "complex", (N_RD2 - P_OUTPUTS,)),
    ("crm_poles", "complex", (N_RD2,)),
    ("epsilon", "scalar", None),
    ("epsilon_min", "scalar", None),
    ("epsilon_min_nominal", "scalar", None),
    ("epsilon_min_seed_uncertainty", "scalar", None),
    ("spr_margin", "scalar", None),
    ("a1_1", "scalar", None),
    ("a1_0", "scalar", None),
    ("tau_nominal_s", "scalar", None),
)
#: Fields of `GainPoint.rd1` (`Rd1Gains`), stored in the point's "rd1" object.
RD1_FIELDS: tuple[FieldSpec, ...] = (
    ("A", "matrix", (N_RD1, N_RD1)),
    ("B", "matrix", (N_RD1, M_INPUTS)),
    ("Bs", "matrix", (N_RD1, P_OUTPUTS - M_INPUTS)),
    ("Bbar", "matrix", (N_RD1, P_OUTPUTS)),
    ("Bz", "matrix", (N_RD1, R_TRACKED)),
    ("C", "matrix", (P_OUTPUTS, N_RD1)),
    ("Cz", "matrix", (R_TRACKED, N_RD1)),
    ("Dz", "matrix", (R_TRACKED, M_INPUTS)),
    ("S", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("S_m", "matrix", (M_INPUTS, P_OUTPUTS)),
    ("Rinv", "matrix", (P_OUTPUTS, P_OUTPUTS)),
    ("L", "matrix", (N_RD1, P_OUTPUTS)),
    ("K", "matrix", (M_INPUTS, N_RD1)),
    ("P_kyp", "matrix", (N_RD1, N_RD1)),
    ("zeros", "complex", (N_RD1 - P_OUTPUTS,)),
    ("crm_poles", "complex", (N_RD1,)),
    ("epsilon", "scalar", None),
    ("epsilon_min", "scalar", None),
    ("spr_margin", "scalar", None),
)


def frozen_array(array: Any) -> np.ndarray:
    """A read-only copy of `array` (table points never change once built or loaded)."""
    out = np.array(array, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class GainPoint:
    """One gain-table point: the trim, the output scaling and the rd2 and rd1 designs there.

    Design-model coordinates x = [V, alpha, theta, q, eta, eta_dot, u_ao, u_ec, w_eta, w_Az]
    (deviations from the trim), y = y_scale * [q, w_eta, w_Az], z = Cz x, u_bl = -K x_m. The flight
    controller flies a list of these (it reads eta_rad, trim_state, trim_input, y_scale, rd2, rd1).
    """

    eta_deg: float
    trim_state: np.ndarray     # (7,)
    trim_input: np.ndarray     # (5,)
    y_scale: np.ndarray        # (3,)
    rd2: Rd2Gains
    rd1: Rd1Gains
    baseline_margins: dict[str, Any] = field(default_factory=dict)
    lemma1_seed_uncertainty: dict[str, Any] = field(default_factory=dict)
    # The table's designed adaptation parameters (params.adaptation, project issue 23): the same object at
    # every point, set by the loader and the builder, so whoever flies the points flies the table's rates.
    adaptation: AdaptationConfig | None = field(default=None, compare=False)

    @property
    def eta_rad(self) -> float:
        """The trim dihedral in rad (the schedule's variable)."""
        return math.radians(self.eta_deg)

    @property
    def slowest_zero(self) -> complex:
        """Squared-up zero of the rd2 design with the largest real part."""
        zeros = self.rd2.zeros
        return complex(zeros[np.argmax(zeros.real)])

    @property
    def fastest_crm_pole(self) -> complex:
        """eig(A - L C) of the rd2 design with the most negative real part."""
        poles = self.rd2.crm_poles
        return complex(poles[np.argmin(poles.real)])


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

    @property
    def adaptation(self) -> AdaptationConfig:
        """The designed adaptation parameters (``params.adaptation``, project issue 23), validated at load."""
        return AdaptationConfig.from_dict(self.params["adaptation"], "params.adaptation")

    def point_at(self, eta_deg: float, tol_deg: float = 1e-9) -> GainPoint:
        """The grid point at `eta_deg` (exact grid value; interpolation is the runtime's job)."""
        for point in self.points:
            if abs(point.eta_deg - eta_deg) <= tol_deg:
                return point
        raise GainTableError(f"no gain-table point at eta = {eta_deg} deg (grid {self.eta_grid_deg.tolist()})")


# ---------------------------------------------------------------- serialization

def _encode(where: str, kind: str, value: Any) -> Any:
    if value is None:
        raise GainTableError(f"{where}: not set (None); a table point needs the whole design record")
    if kind == "scalar":
        return float(value)
    if kind == "complex":
        arr = np.asarray(value, dtype=complex).ravel()
        return [[float(z.real), float(z.imag)] for z in arr]
    return np.asarray(value, dtype=float).tolist()


def _point_to_json(point: GainPoint, where: str) -> dict[str, Any]:
    data = {key: _encode(f"{where}.{key}", kind, getattr(point, key)) for key, kind, _ in POINT_FIELDS}
    data.update({key: _encode(f"{where}.{key}", kind, getattr(point.rd2, key)) for key, kind, _ in RD2_FIELDS})
    data["rd1"] = {key: _encode(f"{where}.rd1.{key}", kind, getattr(point.rd1, key)) for key, kind, _ in RD1_FIELDS}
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
        "points": [_point_to_json(p, f"points[{i}]") for i, p in enumerate(table.points)],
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

def _shown(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages (an int too long to print is described)."""
    try:
        text = repr(value)
    except ValueError:   # an int beyond sys.get_int_max_str_digits
        return f"an integer of {value.bit_length()} bits"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _finite_number(value: Any) -> float | None:
    """``value`` as a float when it is a finite JSON number (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:   # an integer beyond the float range
        return None
    return number if math.isfinite(number) else None


def _decode(where: str, kind: str, shape: tuple[int, ...] | None, value: Any) -> Any:
    if kind == "scalar":
        number = _finite_number(value)
        if number is None:
            raise GainTableError(f"{where}: expected a finite number, got {_shown(value)}")
        return number
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise GainTableError(f"{where}: not a numeric array ({exc})") from exc
    if kind == "complex":
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise GainTableError(f"{where}: expected a list of [re, im] pairs, got shape {arr.shape}")
        if shape is not None and arr.shape[0] != shape[0]:
            raise GainTableError(f"{where}: expected {shape[0]} complex values, got {arr.shape[0]}")
        if not np.all(np.isfinite(arr)):
            raise GainTableError(f"{where}: contains non-finite values")
        return frozen_array(arr[:, 0] + 1j * arr[:, 1])
    if shape is not None and arr.shape != shape:
        raise GainTableError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GainTableError(f"{where}: contains non-finite values")
    return frozen_array(arr)


def _require(mapping: Any, key: str, where: str) -> Any:
    if not isinstance(mapping, dict):
        raise GainTableError(f"{where}: expected an object, got {type(mapping).__name__}")
    if key not in mapping:
        raise GainTableError(f"{where}.{key}: missing field")
    return mapping[key]


def _decode_fields(data: Any, fields: tuple[FieldSpec, ...], where: str) -> dict[str, Any]:
    return {key: _decode(f"{where}.{key}", kind, shape, _require(data, key, where)) for key, kind, shape in fields}


def _point_from_json(data: Any, where: str) -> GainPoint:
    values = _decode_fields(data, POINT_FIELDS, where)
    rd2 = Rd2Gains(**_decode_fields(data, RD2_FIELDS, where))
    rd1 = Rd1Gains(**_decode_fields(_require(data, "rd1", where), RD1_FIELDS, f"{where}.rd1"))
    objects = {}
    for key in ("baseline_margins", "lemma1_seed_uncertainty"):
        objects[key] = _require(data, key, where)
        if not isinstance(objects[key], dict):
            raise GainTableError(f"{where}.{key}: expected an object")
    return GainPoint(**values, rd2=rd2, rd1=rd1, **objects)


def verify_kyp_matrix(a: np.ndarray, bbar: np.ndarray, c: np.ndarray, s: np.ndarray, l_gain: np.ndarray,
                      p_mat: np.ndarray, name: str) -> None:
    """Re-check a stored certificate of Lemma 1: P > 0, P Bbar = (S C)^T, P A_L + A_L^T P < 0 with
    A_L = A - L C (raises `GainTableError` naming ``name``)."""
    with np.errstate(all="ignore"):   # a huge (finite) stored entry overflows: refused below, not warned
        a_l = a - l_gain @ c
        cbar = s @ c
        p_sym = 0.5 * (p_mat + p_mat.T)
        lyap = p_sym @ a_l + a_l.T @ p_sym
        if not all(np.all(np.isfinite(m)) for m in (a_l, cbar, p_sym, lyap)):
            raise GainTableError(f"{name}: the stored design overflows (A - L C, S C or P A_L + A_L^T P is not "
                                 f"finite); it cannot be a KYP certificate")
        try:
            p_min = float(np.min(np.linalg.eigvalsh(p_sym)))
            lyap_max = float(np.max(np.linalg.eigvalsh(0.5 * (lyap + lyap.T))))
        except np.linalg.LinAlgError as exc:
            raise GainTableError(f"{name}: eigenvalues of the stored KYP matrix cannot be computed ({exc})") from exc
        kyp_res = float(np.linalg.norm(p_sym @ bbar - cbar.T) / np.linalg.norm(cbar))
    if not p_min > 0:
        raise GainTableError(f"{name}: stored KYP matrix is not positive definite, lambda_min(P) = {p_min:.3g}")
    if not lyap_max < 0:
        raise GainTableError(f"{name}: stored KYP matrix fails P A_L + A_L^T P < 0, lambda_max = {lyap_max:.3g}")
    if not kyp_res < 1e-6:
        raise GainTableError(f"{name}: stored KYP matrix fails P Bbar = (S C)^T, residual {kyp_res:.3g}")


def _markov_relative_degrees(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[int, ...]:
    """Input relative degree of each column of b (seed Definition 2): the smallest r <= 2 with
    ||C A^(r-1) b_j|| > rtol ||C|| ||A||^(r-1) ||b_j||, 0 if neither (the stored design has only 1 and 2)."""
    norm_a, norm_c = max(float(np.linalg.norm(a, 2)), 1e-300), float(np.linalg.norm(c, 2))
    degrees = []
    for column in b.T:
        scale = RELATIVE_DEGREE_RTOL * norm_c * float(np.linalg.norm(column))
        if np.linalg.norm(c @ column) > scale:
            degrees.append(1)
        elif np.linalg.norm(c @ (a @ column)) > scale * norm_a:
            degrees.append(2)
        else:
            degrees.append(0)
    return tuple(degrees)


def _check_bs1_variant(rd2: Rd2Gains, variant: str, where: str) -> None:
    """The stored B_s1 and Bbar are those of `variant` (control-design.md "Squaring-up"):
    relative degrees of [B2, Bs1] ((2, 2, 1) or (2, 2, 2)), Bbar = [B2^1, Bs1] or
    (a1^1 A + a1^0 I)[B2, Bs1], and n - sum r_i squared-up zeros (raises `GainTableError`)."""
    m = rd2.B2.shape[1]
    n, p = rd2.Bbar.shape
    b_sq = np.hstack([rd2.B2, rd2.Bs1])
    degrees = _markov_relative_degrees(rd2.A, b_sq, rd2.C)
    filtered_columns = p if variant == "filtered-relative-degree-two" else m
    expected_rd = (2,) * filtered_columns + (1,) * (p - filtered_columns)
    if degrees != expected_rd:
        raise GainTableError(f"{where}.Bs1: [B2, Bs1] has input relative degrees {degrees}, the {variant} "
                             f"variant needs {expected_rd}")
    # (14): Bbar2^1 = (a1^1 A + a1^0 I) on the filtered columns of [B2, Bs1]
    filtered = (rd2.a1_1 * rd2.A + rd2.a1_0 * np.eye(n)) @ b_sq[:, :filtered_columns]
    expected_bbar = np.hstack([filtered, b_sq[:, filtered_columns:]])
    if np.linalg.norm(rd2.Bbar - expected_bbar) > 1e-9 * np.linalg.norm(expected_bbar):
        raise GainTableError(f"{where}.Bbar: not the Bbar2^1 of the {variant} variant built from B2, Bs1, A, a1")
    if rd2.zeros.size != n - sum(expected_rd):
        raise GainTableError(f"{where}.zeros: expected {n - sum(expected_rd)} squared-up zeros (n - sum r_i), "
                             f"got {rd2.zeros.size}")


def validate_document(document: Any, source: str = "gain table", verify_certificates: bool = True) -> GainTable:
    """Validate a parsed gain-table document and return the `GainTable` (raises `GainTableError`)."""
    if not isinstance(document, dict):
        raise GainTableError(f"{source}: top level must be a JSON object")
    version = _require(document, "format_version", source)
    if version != FORMAT_VERSION:
        raise GainTableError(f"{source}.format_version: expected {FORMAT_VERSION!r}, got {_shown(version)}")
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
            f"{source}.provenance.content_sha256: stored {_shown(stored_hash)} does not match the content "
            f"({actual_hash!r}); the file was modified or corrupted"
        )
    if not isinstance(points_data, list) or not points_data:
        raise GainTableError(f"{source}.points: expected a non-empty list")
    points = tuple(_point_from_json(p, f"{source}.points[{i}]") for i, p in enumerate(points_data))
    etas = [p.eta_deg for p in points]
    if any(b <= a for a, b in zip(etas, etas[1:], strict=False)):
        raise GainTableError(f"{source}.points: eta_deg must be strictly increasing, got {etas}")
    grid = _require(params, "eta_grid_deg", f"{source}.params")
    if not isinstance(grid, list) or [_finite_number(g) for g in grid] != etas:
        raise GainTableError(f"{source}.params.eta_grid_deg: {_shown(grid)} does not match the points' eta_deg "
                             f"{etas}")
    variant = _require(params, "bs1_variant", f"{source}.params")
    if variant not in BS1_VARIANTS:
        raise GainTableError(f"{source}.params.bs1_variant: expected one of {BS1_VARIANTS}, got {_shown(variant)}")
    design_variant = provenance["design_params"].get("bs1_variant", variant) \
        if isinstance(provenance["design_params"], dict) else variant
    if design_variant != variant:
        raise GainTableError(f"{source}.provenance.design_params.bs1_variant: {_shown(design_variant)} differs from "
                             f"params.bs1_variant {_shown(variant)}")
    for i, p in enumerate(points):
        try:
            with np.errstate(all="ignore"):   # overflowing products fail the checks below, not warn
                _check_bs1_variant(p.rd2, variant, f"{source}.points[{i}]")
        except np.linalg.LinAlgError as exc:
            raise GainTableError(f"{source}.points[{i}].Bs1: the relative degrees of [B2, Bs1] cannot be computed "
                                 f"({exc})") from exc
    for key in ("a1_1", "a1_0"):
        value = _require(params, key, f"{source}.params")
        for i, p in enumerate(points):
            if getattr(p.rd2, key) != value:
                raise GainTableError(f"{source}.points[{i}].{key}: {getattr(p.rd2, key)} differs from params "
                                     f"{_shown(value)}")
    try:   # the adaptation parameters (project issue 23): every field present and valid
        adaptation = AdaptationConfig.from_dict(_require(params, "adaptation", f"{source}.params"),
                                                f"{source}.params.adaptation")
    except ValueError as exc:
        raise GainTableError(str(exc)) from None
    points = tuple(replace(p, adaptation=adaptation) for p in points)
    if verify_certificates:
        for i, p in enumerate(points):
            r2, r1 = p.rd2, p.rd1
            # Lemma 1: P > 0, P Bbar = (S C)^T, P (A - L C) + (A - L C)^T P < 0
            verify_kyp_matrix(r2.A, r2.Bbar, r2.C, r2.S, r2.L, r2.P_kyp, f"{source}.points[{i}].P_kyp")
            verify_kyp_matrix(r1.A, r1.Bbar, r1.C, r1.S, r1.L, r1.P_kyp, f"{source}.points[{i}].rd1.P_kyp")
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
    except UnicodeDecodeError as exc:
        raise GainTableError(f"gain table {path}: not valid JSON: not UTF-8 text ({exc})") from exc
    try:
        document = json.loads(text)
    except ValueError as exc:   # JSONDecodeError, and an integer literal beyond Python's digit limit
        raise GainTableError(f"gain table {path}: not valid JSON ({exc})") from exc
    return validate_document(document, source=str(path), verify_certificates=verify_certificates)
