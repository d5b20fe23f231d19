"""proto.scenario.scenario_to_toml: a loaded scenario written back to TOML reads back equal, floats bit for
bit (spec sitl.md, "Scenarios and the launcher": a campaign writes an overridden scenario for the SITL
processes)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from proto.channels import CHANNELS, CONTROLLER_MODES
from proto.scenario import (
    ACTUATOR_MODELS,
    FAULT_KINDS,
    UNCERTAINTY_SCALE_MAX,
    CommandEvent,
    FaultEvent,
    GustSpec,
    Scenario,
    ScenarioError,
    check_uncertainty_scale,
    load_scenario,
    parse_scenario,
    scenario_to_toml,
)

REPO = Path(__file__).resolve().parents[1]
SCENARIO_SECTIONS = {"scenario", "trim", "actuator", "uncertainty", "sensors", "simulation", "gust", "commands",
                     "faults"}


def _is_scenario_file(path: Path) -> bool:
    """scenarios/ also holds campaign files ([campaign], [grid], ...): not scenarios."""
    with path.open("rb") as f:
        return set(tomllib.load(f)) <= SCENARIO_SECTIONS


SCENARIO_FILES = [p for p in sorted([*(REPO / "scenarios").glob("*.toml"), *(REPO / "simulator").glob("*.toml"),
                                     *(REPO / "tests" / "data").glob("*.toml")]) if _is_scenario_file(p)]
BASE = load_scenario(REPO / "scenarios" / "seed-fig1.toml")


def _assert_identical(a: object, b: object, where: str) -> None:
    """Same types and values; floats bit for bit (0.0 is not -0.0)."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__} ({a!r} vs {b!r})"
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            if f.name != "source":
                _assert_identical(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple):
        assert len(a) == len(b), f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_identical(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert a.hex() == b.hex(), f"{where}: {a!r} != {b!r}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _round_trip(scenario: Scenario) -> Scenario:
    text = scenario_to_toml(scenario)
    assert text.isascii()
    back = parse_scenario(tomllib.loads(text), "elsewhere.toml")
    _assert_identical(scenario, back, "scenario")
    assert back == dataclasses.replace(scenario, source="elsewhere.toml")
    return back


def test_scenario_files_found():
    names = {p.name for p in SCENARIO_FILES}
    assert {"seed-fig1.toml", "seed-fig1-literal.toml", "multi-trim.toml", "effectiveness-loss.toml"} <= names
    assert not any(p.parent.name == "simulator" for p in SCENARIO_FILES)   # default_airframe.toml: airframe


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_scenario_files_round_trip(path: Path, tmp_path: Path):
    scenario = load_scenario(path)
    _round_trip(scenario)
    out = tmp_path / path.name
    out.write_text(scenario_to_toml(scenario), encoding="utf-8")
    assert load_scenario(out) == dataclasses.replace(scenario, source=str(out))


def test_explicit_form_and_no_source():
    text = scenario_to_toml(dataclasses.replace(BASE, source="secret/path.toml"))
    table = tomllib.loads(text)
    assert "preset" not in table["uncertainty"]
    assert {"theta_p", "lambda", "scale"} <= set(table["uncertainty"])
    assert "secret" not in text


def test_awkward_strings_round_trip():
    description = 'a "quoted" \\back\\slash\\\nnew line\r\n\ttab \x00\x1f\x7f \u00e9 \u039b* \U0001f680 \'\'\' """'
    back = _round_trip(dataclasses.replace(BASE, name='n"a\\m\ne', description=description))
    assert back.description == description


def test_every_channel_kind_fault_kind_and_limits():
    commands = []
    t = 0.0
    for spec in CHANNELS:
        if spec.numeric:
            for v in (spec.minimum, spec.maximum, spec.minimum + (spec.maximum - spec.minimum) / 3):
                commands.append(CommandEvent(t, spec.name, spec.to_wire(v)))
        else:
            commands += [CommandEvent(t, spec.name, choice) for choice in spec.choices]
        t += 1.0
    faults = (FaultEvent(1.0, "link_drop", 2.0), FaultEvent(3.0, "sensor_freeze", 0.5),
              FaultEvent(4.0, "actuator_degradation", 10.0, (0.25, 0.0)))
    scenario = dataclasses.replace(
        BASE, commands=tuple(commands), faults=faults, gust=GustSpec(10.0, 3.0, -5.5),
        position_limit_rad=math.radians(20.0), rate_limit_rad_s=math.radians(0.1), actuator_tau_s=(1.5, 4.0),
        sensor_latency_s=0.03, noise_std=(1e-3, 0.0, 0.1), bias=(-0.0, 2e-300, -1e-5), noise_seed=2**63 - 1,
        control_rate_hz=200.0, internal_step_s=0.0025, evaluation_start_s=0.0, controller="baseline",
        actuator_model="unity-dc", uncertainty_scale=-0.0)
    text = scenario_to_toml(scenario)
    assert "position_limit_deg = 20.0" in text and "rate_limit_deg_s = 0.1" in text
    _round_trip(scenario)
    _round_trip(dataclasses.replace(scenario, position_limit_rad=None, rate_limit_rad_s=None, gust=None,
                                    commands=(), faults=()))


def _degree_candidates(r: float) -> list[float]:
    """r / radians(1) and the 6 doubles on either side of it: where a degree value for r can be."""
    x0 = r / math.radians(1.0)
    near = [x0]
    for direction in (math.inf, -math.inf):
        x = x0
        for _ in range(6):
            x = math.nextafter(x, direction)
            near.append(x)
    return near


def _unreachable_radian() -> float:
    """A double that math.radians maps no double to (the product skips about one in ten)."""
    r = 0.9   # r in [0.5, 1) with r / radians(1) in [32, 64): image spacing 1.12 ulp of r
    while True:
        r = math.nextafter(r, 1.0)
        if all(math.radians(x) != r for x in _degree_candidates(r)):
            return r


def test_unrepresentable_values_raise_naming_the_field():
    r = _unreachable_radian()
    with pytest.raises(ValueError, match="position_limit"):
        scenario_to_toml(dataclasses.replace(BASE, position_limit_rad=r))
    with pytest.raises(ValueError, match="rate_limit"):
        scenario_to_toml(dataclasses.replace(BASE, rate_limit_rad_s=r))
    with pytest.raises(ValueError, match=r"commands\[0\]\.surface_limit_deg"):
        scenario_to_toml(dataclasses.replace(BASE, commands=(CommandEvent(0.0, "surface_limit", r),)))
    with pytest.raises(ValueError, match="extra"):
        scenario_to_toml(dataclasses.replace(BASE, extra={"campaign": 1}))
    with pytest.raises(ValueError, match=r"faults\[0\]\.effectiveness"):
        scenario_to_toml(dataclasses.replace(BASE, faults=(FaultEvent(1.0, "link_drop", 1.0, (0.5, 0.5)),)))
    with pytest.raises(ValueError, match="scenario.description"):
        scenario_to_toml(dataclasses.replace(BASE, description="lone \ud800 surrogate"))
    with pytest.raises(ValueError, match="sensors.seed"):
        scenario_to_toml(dataclasses.replace(BASE, noise_seed=2**63))
    with pytest.raises(ValueError, match=r"commands\[0\]\.channel"):
        scenario_to_toml(dataclasses.replace(BASE, commands=(CommandEvent(0.0, "nope", 1.0),)))
    # invalid values: the loader's own message
    with pytest.raises(ValueError, match=r"commands\[0\]\.eta_deg"):
        scenario_to_toml(dataclasses.replace(BASE, commands=(CommandEvent(0.0, "eta", math.radians(30.0)),)))
    with pytest.raises(ValueError, match=r"commands\[0\]\.mode"):
        scenario_to_toml(dataclasses.replace(BASE, commands=(CommandEvent(0.0, "mode", "rd9"),)))
    with pytest.raises(ValueError, match="gust.amplitude_ft_s"):
        scenario_to_toml(dataclasses.replace(BASE, gust=GustSpec(0.0, 1.0, 51.0)))
    with pytest.raises(ValueError, match="scenario.duration_s"):
        scenario_to_toml(dataclasses.replace(BASE, duration_s=math.inf))


# --- Property: random valid scenarios ---------------------------------------------------------------------------

def _finite(**kw) -> st.SearchStrategy[float]:
    return st.floats(allow_nan=False, allow_infinity=False, **kw)


def _positive(max_value: float | None = None) -> st.SearchStrategy[float]:
    return _finite(min_value=0.0, max_value=max_value, exclude_min=True)


_limit_rad = st.one_of(st.none(), _positive(1e300).map(math.radians).filter(lambda r: r > 0),
                       _positive(1e300))   # the latter: any double, representable or not (checked below)


@st.composite
def _commands(draw, duration: float) -> tuple[CommandEvent, ...]:
    times = sorted(draw(st.lists(_finite(min_value=0.0, max_value=duration), max_size=8)))
    out = []
    for t in times:
        spec = draw(st.sampled_from(CHANNELS))
        if spec.numeric:
            value = spec.to_wire(draw(_finite(min_value=spec.minimum, max_value=spec.maximum)))
        else:
            value = draw(st.sampled_from(spec.choices))
        out.append(CommandEvent(t, spec.name, value))
    return tuple(out)


@st.composite
def _faults(draw, duration: float) -> tuple[FaultEvent, ...]:
    out = []
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(FAULT_KINDS))
        eff = (1.0, 1.0)
        if kind == "actuator_degradation":
            eff = draw(st.tuples(_finite(min_value=0.0), _finite(min_value=0.0)))
        out.append(FaultEvent(draw(_finite(min_value=0.0, max_value=duration)), kind, draw(_positive()), eff))
    return tuple(out)


@st.composite
def _scenarios(draw) -> Scenario:
    duration = draw(_positive(86_400.0))
    evaluation_start = duration * draw(_finite(min_value=0.0, max_value=1.0, exclude_max=True))
    assume(evaluation_start < duration)
    rate = draw(_finite(min_value=10.0, max_value=2000.0))
    period = 1.0 / rate
    n = draw(st.integers(math.ceil(period / 0.05), math.ceil(period / 0.05) + 50))
    latency = draw(st.integers(0, int(10.0 * rate) - 1)) / rate
    return dataclasses.replace(
        BASE,
        name=draw(st.text(min_size=1, max_size=20)), description=draw(st.text(max_size=40)),
        duration_s=duration, evaluation_start_s=evaluation_start,
        controller=draw(st.sampled_from(CONTROLLER_MODES)),
        eta0_deg=draw(_finite(min_value=0.0, max_value=20.0)), speed_ft_s=draw(_positive()),
        altitude_ft=draw(_finite(min_value=0.0)), alpha_deg=draw(_finite(min_value=-15.0, max_value=15.0)),
        actuator_tau_s=draw(st.one_of(_positive().map(lambda t: (t, t)), st.tuples(_positive(), _positive()))),
        position_limit_rad=draw(_limit_rad), rate_limit_rad_s=draw(_limit_rad),
        actuator_model=draw(st.sampled_from(ACTUATOR_MODELS)),
        uncertainty_theta_p_t=draw(st.tuples(*[st.tuples(*[_finite()] * 6)] * 2)),
        uncertainty_lambda=draw(st.tuples(*[st.tuples(_finite(), _finite())] * 2)),
        uncertainty_scale=draw(_finite(min_value=0.0, max_value=UNCERTAINTY_SCALE_MAX)),
        noise_std=draw(st.tuples(*[_finite(min_value=0.0)] * 3)), bias=draw(st.tuples(*[_finite()] * 3)),
        noise_seed=draw(st.integers(0, 2**63 - 1)), sensor_latency_s=latency,
        control_rate_hz=rate, internal_step_s=period / n,
        gust=draw(st.none() | st.builds(GustSpec, _finite(min_value=0.0), _positive(),
                                        _finite(min_value=-50.0, max_value=50.0))),
        commands=draw(_commands(duration)), faults=draw(_faults(duration)))


def _representable_rad(r: float | None) -> bool:
    if r is None:
        return True
    return any(math.isfinite(x) and x > 0 and math.radians(x) == r for x in _degree_candidates(r))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_scenarios())
def test_random_scenarios_round_trip(scenario: Scenario):
    if _representable_rad(scenario.position_limit_rad) and _representable_rad(scenario.rate_limit_rad_s):
        _round_trip(scenario)
    else:
        with pytest.raises(ValueError, match="limit"):
            scenario_to_toml(scenario)


@settings(max_examples=200, deadline=None)
@given(data=st.data(), spec=st.sampled_from([c for c in CHANNELS if c.numeric]))
def test_numeric_command_values_round_trip_exactly(data, spec):
    unit_value = data.draw(_finite(min_value=spec.minimum, max_value=spec.maximum))
    scenario = dataclasses.replace(BASE, commands=(CommandEvent(0.0, spec.name, spec.to_wire(unit_value)),))
    _round_trip(scenario)


# --- Bad scenario files: one message naming the file, the field and the value (issue 25, item 17) ------------

_MINIMAL = '[scenario]\nduration_s = 10.0\n[trim]\neta_deg = 10.0\n'

# (what the file adds to a minimal scenario, the field the message names, the value as the message shows it)
BAD_FILES = [
    ("[uncertainty]\nscale = -1\n", "uncertainty.scale", "got -1.0"),
    ("[uncertainty]\nscale = 1e6\n", "uncertainty.scale", "got 1000000.0"),
    ("[uncertainty]\nscale = 100.5\n", "uncertainty.scale", "got 100.5"),
    ("[uncertainty]\nscale = nan\n", "uncertainty.scale", "got nan"),
    ('[uncertainty]\nscale = "1"\n', "uncertainty.scale", "got '1'"),
    ("[sensors]\nnoise_std = [0.0, 0.0]\n", "sensors.noise_std", "got an array of 2 numbers [0.0, 0.0]"),
    ("[sensors]\nnoise_std = [[0.0, 0.0, 0.0]]\n", "sensors.noise_std",
     "got an array of 1 array [[0.0, 0.0, 0.0]]"),
    ("[sensors]\nnoise_std = [0.0, -0.5, 0.0]\n", "sensors.noise_std[1] (eta)", "got -0.5 rad"),
    ('[sensors]\nbias = [0.0, 0.0, "x"]\n', "sensors.bias[2] (A_z, ft/s^2)", "got 'x'"),
    ("[sensors]\nbias = 0.1\n", "sensors.bias", "got 0.1"),
    ("[uncertainty]\ntheta_p = [[0, 1], [0, 0]]\n", "uncertainty.theta_p[0]", "got an array of 2 numbers [0, 1]"),
    ("[uncertainty]\nlambda = [1, 0, 0, 1]\n", "uncertainty.lambda", "got an array of 4 numbers [1, 0, 0, 1]"),
    ('[uncertainty]\nlambda = [[1, 0], ["x", 1]]\n', "uncertainty.lambda[1][0]", "got 'x'"),
    ("[actuator]\ntime_constant_s = [1.0, -2.0]\n", "actuator.time_constant_s[1]", "got -2.0"),
    ("[actuator]\ntime_constant_s = [1.0]\n", "actuator.time_constant_s", "got an array of 1 number [1.0]"),
    ("[trim.nested]\nx = 1\n", "unknown field trim.nested", "trim.nested"),
    ("[wind]\nx = 1\n", "unknown section [wind]", "[wind]"),
    ("[scenario2]\n", "unknown section [scenario2]", "[scenario2]"),
    ('[[faults]]\ntime_s = 1.0\nkind = "actuator_degradation"\nduration_s = 1.0\neffectiveness = [1.0]\n',
     "faults[0].effectiveness", "got an array of 1 number [1.0]"),
    ('[[faults]]\ntime_s = 1.0\nkind = "fire"\nduration_s = 1.0\n', "faults[0].kind", "got 'fire'"),
    ("[[commands]]\ntime_s = 2.0\naz = 1.0\n[[commands]]\ntime_s = 1.0\naz = 1.0\n", "commands",
     "got times_s [2.0, 1.0]"),
    ("[[commands]]\ntime_s = 1.0\n", "commands[0] must set exactly one of", "got none"),
    ("[simulation]\ncontrol_rate_hz = 100.0\ninternal_step_s = 0.003\n", "simulation.internal_step_s",
     "got 0.003 s"),
    ("[sensors]\nlatency_s = 0.015\n", "sensors.latency_s", "got 0.015 s"),
    ("[adaptation]\ngamma_m = -1.0\n", "adaptation.gamma_m", "got -1.0"),
]


def _bad_file_cases():
    extra = [("duration", '[scenario]\nduration_s = -1\n[trim]\neta_deg = 10.0\n', "scenario.duration_s",
              "got -1.0"),
             ("evaluation", '[scenario]\nduration_s = 10.0\nevaluation_start_s = 20.0\n[trim]\neta_deg = 10.0\n',
              "scenario.evaluation_start_s", "got 20.0 s"),
             ("name", '[scenario]\nname = ""\nduration_s = 10.0\n[trim]\neta_deg = 10.0\n', "scenario.name",
              "got ''"),
             ("eta", '[scenario]\nduration_s = 10.0\n[trim]\neta_deg = 30.0\n', "trim.eta_deg", "got 30.0"),
             ("eta-missing", '[scenario]\nduration_s = 10.0\n', "trim.eta_deg is required", "required"),
             ("gust-not-a-table", 'gust = "strong"\n' + _MINIMAL, "[gust] must be a table", "got 'strong'"),
             ("not-toml", "[scenario\n", "the scenario file is not valid TOML", "not valid TOML")]
    cases = [pytest.param(_MINIMAL + text, field, shown, id=field.split()[0] + f"-{i}")
             for i, (text, field, shown) in enumerate(BAD_FILES)]
    cases += [pytest.param(text, field, shown, id=name) for name, text, field, shown in extra]
    return cases


@pytest.mark.parametrize("text, field, shown", _bad_file_cases())
def test_bad_scenario_files_are_refused_naming_the_file_the_field_and_the_value(tmp_path: Path, text, field, shown):
    path = tmp_path / "bad-scenario.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as refused:
        load_scenario(path)
    message = str(refused.value)
    assert message.startswith(f"{path}: "), message        # one form: FILE: field ..., got VALUE
    assert field in message and shown in message, message
    assert "\n" not in message, message                     # one line
    assert "[[" not in message or "an array of 1 array" in message, message   # no unexplained nesting


def test_a_missing_scenario_file_is_named(tmp_path: Path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match=r"nope\.toml: the scenario file does not exist"):
        load_scenario(path)


def test_uncertainty_scale_range_and_its_check_for_command_line_overrides(tmp_path: Path):
    for scale in (0.0, 0.3, 1.0, UNCERTAINTY_SCALE_MAX):
        path = tmp_path / "ok.toml"
        path.write_text(_MINIMAL + f"[uncertainty]\npreset = \"seed\"\nscale = {scale!r}\n", encoding="utf-8")
        assert load_scenario(path).uncertainty_scale == scale
        assert check_uncertainty_scale(scale, "--uncertainty-scale") == scale
    for bad in (-1.0, -1e-9, 1e6, math.inf, math.nan, True, "0.5", None):
        with pytest.raises(ScenarioError, match=r"^--uncertainty-scale must be .*, got "):
            check_uncertainty_scale(bad, "--uncertainty-scale")
    with pytest.raises(ScenarioError, match=r"^uncertainty\.scale must be in \[0, 100\]"):
        check_uncertainty_scale(-1)
    # an overridden scenario outside the range cannot be written for the SITL processes either
    with pytest.raises(ScenarioError, match="uncertainty.scale"):
        scenario_to_toml(dataclasses.replace(BASE, uncertainty_scale=1e6))


def test_shipped_scenarios_are_inside_the_scale_range():
    assert SCENARIO_FILES
    for path in SCENARIO_FILES:
        assert 0.0 <= load_scenario(path).uncertainty_scale <= UNCERTAINTY_SCALE_MAX, path
