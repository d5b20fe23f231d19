"""Scenario files (TOML): the contract between the launcher, the simulator and the ground
(spec sitl.md, "Scenarios and the launcher").

A scenario gives the initial trim, duration, controller, actuator truth, uncertainty, sensor
errors, gusts, faults on a timeline and the command sequence. Loading validates every field and
refuses a bad file with one message in one form, ``FILE: section.field must be ..., got VALUE``
(issue 25, item 17): it names the file, the field (``[i]`` for an element of an array) and the
value, an array described by its shape and shown compactly; nothing is half-applied. Units in the
file are the user's (deg, s, ft/s^2); the loaded object carries model units (rad).

``uncertainty.scale`` multiplies the seed's Theta_p* (seed eq. 8, direction kept) and lies in
[0, :data:`UNCERTAINTY_SCALE_MAX`]; :func:`check_uncertainty_scale` is the check, for the command-line
overrides of the scale too.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from proto.adaptation import OVERRIDE_FIELDS, AdaptationError, parse_overrides
from proto.channels import CHANNEL_BY_NAME, CHANNEL_BY_SCENARIO_KEY, CONTROLLER_MODES
from proto.fault_kinds import (
    COMMON_FAULT_FIELDS,
    EFFECTIVENESS,
    EXTRA_FAULT_FIELDS,
    FAULT_KIND_BY_NAME,
    FAULT_KIND_REGISTRY,
    FAULT_KINDS,
)
from proto.toml_fields import TomlTable, compact, number_value, shown_value

CONTROLLERS = CONTROLLER_MODES
ACTUATOR_MODELS = ("seed", "unity-dc")   # vfa-model.md "Actuators and uncertainty"; simulator/plant.py


class ScenarioError(ValueError):
    """The scenario is invalid; the message names the file (from :func:`load_scenario`), the field and
    the value."""


@dataclass(frozen=True)
class CommandEvent:
    time_s: float
    channel: str          # a proto/channels.py channel name
    value: float | str    # numeric channels: in the channel's wire unit (A_z ft/s^2, eta rad); else the choice


@dataclass(frozen=True)
class FaultEvent:
    time_s: float
    kind: str             # a proto/fault_kinds.py kind name
    duration_s: float
    # The kinds' extra fields (proto.fault_kinds.EXTRA_FAULT_FIELDS), at their registry default on the kinds
    # that do not take them:
    effectiveness: tuple[float, float] = (1.0, 1.0)   # actuator_degradation: multipliers [d_ao, d_ec]


@dataclass(frozen=True)
class GustSpec:
    start_s: float
    duration_s: float
    amplitude_ft_s: float     # vertical (inertial Z, positive down) 1-cos gust, all panels


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    evaluation_start_s: float
    controller: str
    eta0_deg: float
    speed_ft_s: float
    altitude_ft: float
    alpha_deg: float
    actuator_tau_s: tuple[float, float]
    position_limit_rad: float | None
    rate_limit_rad_s: float | None
    uncertainty_theta_p_t: tuple[tuple[float, ...], ...]
    uncertainty_lambda: tuple[tuple[float, float], tuple[float, float]]
    uncertainty_scale: float
    noise_std: tuple[float, float, float]
    bias: tuple[float, float, float]
    noise_seed: int
    control_rate_hz: float
    internal_step_s: float
    commands: tuple[CommandEvent, ...]
    faults: tuple[FaultEvent, ...] = ()
    gust: GustSpec | None = None
    source: str = ""
    description: str = ""
    sensor_latency_s: float = 0.0
    actuator_model: str = "seed"       # ACTUATOR_MODELS: "seed" = seed eq. (9), "unity-dc" = tau u_p' = u - u_p
    # [adaptation]: overrides of the gain table's adaptation parameters (proto.adaptation), sorted pairs
    adaptation: tuple[tuple[str, Any], ...] = ()
    extra: dict = field(default_factory=dict)

    def command_value_at(self, channel: str, time_s: float, default):
        """The value a channel holds at ``time_s`` (last event at or before it)."""
        value = default
        for ev in self.commands:
            if ev.channel == channel and ev.time_s <= time_s + 1e-12:
                value = ev.value
        return value


SEED_THETA_P_T = ((0.001, 1.83, 0.0, -0.002, -0.035, -0.59),    # d_ao row
                  (0.006, -4.52, 0.0, 0.005, 0.041, 1.47))      # d_ec row
SEED_LAMBDA = ((0.79, 0.52), (0.53, 0.91))
NO_THETA = ((0.0,) * 6, (0.0,) * 6)
IDENTITY = ((1.0, 0.0), (0.0, 1.0))

#: The largest ``uncertainty.scale`` (issue 25, item 17). The scale multiplies the seed's Theta_p*: 0 is no
#: matched uncertainty, 1 the seed's literal values (scenarios/seed-fig1-literal.toml; the shipped scenarios
#: fly 0.3-1.0, the studies scan 0-1 and the Fig. 1 criterion's stability scan stops at 10). 100 is the
#: largest factor the seed's literature puts on these values (a later paper prints columns 100x larger,
#: docs/spec/vfa-model.md "Actuators and uncertainty") and the bound the campaign grid already applies to
#: its uncertainty_scale axis (sitl/campaign/spec.py), so a scenario file, a grid value and a command-line
#: override are held to one range. Scale 100 puts ||Theta_p*||_2 near 510, far outside Assumption 5
#: (Psi_max 30, left at scale ~5.9: sitl/analysis/assumptions.py warns there and does not refuse). A negative scale
#: would flip the seed's direction: give that Theta_p* explicitly as uncertainty.theta_p.
UNCERTAINTY_SCALE_MAX = 100.0

#: (name, unit) of the elements of sensors.noise_std and sensors.bias, in order.
SENSOR_COMPONENTS = (("q", "rad/s"), ("eta", "rad"), ("A_z", "ft/s^2"))
#: (name, unit) of the elements of a fault's effectiveness: multipliers on the controlled surfaces u_p.
SURFACE_MULTIPLIERS = EFFECTIVENESS.components   # proto/fault_kinds.py

#: The sections of a scenario file and the fields of each, sorted as messages list them (the array-of-tables
#: sections check their own).
_KNOWN: dict[str, tuple[str, ...]] = {section: tuple(sorted(keys)) for section, keys in sorted({
    "scenario": {"name", "description", "duration_s", "evaluation_start_s", "controller"},
    "trim": {"eta_deg", "speed_ft_s", "altitude_ft", "alpha_deg"},
    "actuator": {"time_constant_s", "position_limit_deg", "rate_limit_deg_s", "model"},
    "uncertainty": {"preset", "theta_p", "lambda", "theta_p_t", "lambda_star", "scale"},
    "sensors": {"noise_std", "bias", "seed", "latency_s"},
    "simulation": {"control_rate_hz", "internal_step_s"},
    "gust": {"start_s", "duration_s", "amplitude_ft_s"},
    "adaptation": set(OVERRIDE_FIELDS),
    "commands": set(),
    "faults": set(),
}.items())}
_TABLE_ARRAYS = ("commands", "faults")
#: The fields of a [[faults]] entry, sorted: the common ones and every kind's extra ones (proto/fault_kinds.py).
_FAULT_FIELDS = tuple(sorted({*COMMON_FAULT_FIELDS, *(extra.name for extra in EXTRA_FAULT_FIELDS)}))


def check_uncertainty_scale(value: object, field: str = "uncertainty.scale") -> float:
    """``value`` as a Theta_p* scale: a finite number in [0, UNCERTAINTY_SCALE_MAX] (see that constant for
    why); else ScenarioError naming ``field`` (a file field, or an option such as ``--uncertainty-scale``)
    and the value. Issue 25, item 17."""
    scale = number_value(value, field, ScenarioError)
    if not 0.0 <= scale <= UNCERTAINTY_SCALE_MAX:
        raise ScenarioError(f"{field} must be in [0, {UNCERTAINTY_SCALE_MAX:g}] (a factor on the seed's Theta_p*, "
                            f"unitless), got {scale!r}")
    return scale


def parse_scenario(table: dict, source: str = "<scenario>") -> Scenario:
    """The scenario of a decoded scenario file; ScenarioError ``SOURCE: field ...`` when it is invalid."""
    try:
        return _parse_table(table, source)
    except ScenarioError as error:   # every message in one form, naming the file (issue 25, item 17)
        raise ScenarioError(f"{source}: {error}") from None


def _parse_table(table: dict, source: str = "<scenario>") -> Scenario:
    """:func:`parse_scenario` without the file name in its messages (``source`` is Scenario.source and
    gives the default name). The fields are read with proto.toml_fields (project issue 26, item 8)."""
    document = TomlTable(table, "", ScenarioError)
    document.check_sections(_KNOWN, arrays=_TABLE_ARRAYS)
    sc = document.table("scenario")
    name = sc.string("name", Path(source).stem, non_empty=True)
    if not name:   # the default, from a nameless source
        raise ScenarioError(f"scenario.name must be a non-empty string, got {shown_value(name)}")
    duration = sc.number("duration_s", positive=True, hi=86_400.0)
    eval_start = sc.number("evaluation_start_s", 0.0, lo=0.0)
    if eval_start >= duration:
        raise ScenarioError(f"scenario.evaluation_start_s must be < scenario.duration_s ({duration!r} s), "
                            f"got {eval_start!r} s")
    controller = sc.string("controller", "rd2", choices=CONTROLLERS)

    tr = document.table("trim")
    eta0 = tr.number("eta_deg", lo=0.0, hi=20.0)
    speed = tr.number("speed_ft_s", 68.0, positive=True)
    alt = tr.number("altitude_ft", 40_000.0, lo=0.0)
    alpha = tr.number("alpha_deg", 2.8, lo=-15.0, hi=15.0)

    act = document.table("actuator")
    tau_raw = act.raw("time_constant_s", 1.0)
    if isinstance(tau_raw, list):
        if len(tau_raw) != 2:
            raise ScenarioError(f"actuator.time_constant_s must be a number or an array of 2 numbers [d_ao; d_ec] "
                                f"(s), got {shown_value(tau_raw)}")
        taus = act.numbers("time_constant_s", 2, positive=True)
    else:
        t = act.number("time_constant_s", 1.0, positive=True)
        taus = (t, t)
    pos_lim = act.number("position_limit_deg", None, positive=True)
    pos_lim = None if pos_lim is None else math.radians(pos_lim)
    rate_lim = act.number("rate_limit_deg_s", None, positive=True)
    rate_lim = None if rate_lim is None else math.radians(rate_lim)
    actuator_model = act.string("model", "seed", choices=ACTUATOR_MODELS)

    un = document.table("uncertainty")
    preset = un.raw("preset", "none")
    if preset not in ("seed", "none"):
        raise ScenarioError(f"uncertainty.preset must be 'seed' or 'none', got {shown_value(preset)}")
    theta = SEED_THETA_P_T if preset == "seed" else NO_THETA
    lam = SEED_LAMBDA if preset == "seed" else IDENTITY
    # Explicit matrices override the preset. theta_p: Theta_p*^T, 2x6, rows [d_ao, d_ec], columns
    # [V, alpha, theta, q, eta, eta_dot] (seed eq. 8, model units); lambda: Lambda*, 2x2. The older
    # names theta_p_t and lambda_star are accepted; giving both spellings is an error.
    for new, old in (("theta_p", "theta_p_t"), ("lambda", "lambda_star")):
        if new in un and old in un:
            raise ScenarioError(f"uncertainty.{new} and uncertainty.{old} are the same matrix: give one")
    theta = un.matrix("theta_p" if "theta_p" in un else "theta_p_t", 2, 6, theta)
    lam = un.matrix("lambda" if "lambda" in un else "lambda_star", 2, 2, lam)
    scale = check_uncertainty_scale(un.raw("scale")) if "scale" in un else 1.0   # issue 25, item 17

    se = document.table("sensors")
    noise = se.numbers("noise_std", 3, (0.0, 0.0, 0.0), components=SENSOR_COMPONENTS, lo=0.0)
    bias = se.numbers("bias", 3, (0.0, 0.0, 0.0), components=SENSOR_COMPONENTS)
    seed = se.integer("seed", 0, lo=0)

    latency = se.number("latency_s", 0.0, lo=0.0, hi=10.0)
    sim = document.table("simulation")
    rate = sim.number("control_rate_hz", 100.0, lo=10.0, hi=2000.0)
    internal = sim.number("internal_step_s", 1.0 / rate, positive=True, hi=0.05)
    period = 1.0 / rate
    steps_per_period = period / internal   # inf for a subnormal internal_step_s: not a divisor either
    if not math.isfinite(steps_per_period) or abs(round(steps_per_period) * internal - period) > 1e-9:
        raise ScenarioError(f"simulation.internal_step_s must divide the control period ({period!r} s), "
                            f"got {internal!r} s")
    if abs(round(latency * rate) - latency * rate) > 1e-6:
        raise ScenarioError(f"sensors.latency_s must be a whole number of control periods ({period!r} s), "
                            f"got {latency!r} s")

    gust = None
    if "gust" in document:
        g = document.table("gust")
        gust = GustSpec(g.number("start_s", lo=0.0), g.number("duration_s", positive=True),
                        g.number("amplitude_ft_s", lo=-50.0, hi=50.0))

    try:
        adaptation = parse_overrides(table.get("adaptation", {}), "adaptation")
    except AdaptationError as exc:
        raise ScenarioError(str(exc)) from None

    commands = []
    keys = tuple(CHANNEL_BY_SCENARIO_KEY)   # proto/channels.py: one key per command channel
    for c in document.tables("commands"):
        c.check_known(("time_s", *keys))
        t = c.number("time_s", lo=0.0, hi=duration)
        present = [k for k in keys if k in c]
        if len(present) != 1:
            raise ScenarioError(f"{c.where} must set exactly one of {', '.join(keys)}, got "
                                f"{', '.join(present) if present else 'none'}")
        spec = CHANNEL_BY_SCENARIO_KEY[present[0]]
        if spec.numeric:
            value = c.number(spec.scenario_key, lo=spec.minimum, hi=spec.maximum)
            commands.append(CommandEvent(t, spec.name, spec.to_wire(value)))
        else:
            commands.append(CommandEvent(t, spec.name, c.string(spec.scenario_key, choices=spec.choices)))
    times = [c.time_s for c in commands]
    if times != sorted(times):
        raise ScenarioError(f"commands must be in time order, got times_s {compact(times)}")

    faults = []
    for f in document.tables("faults"):
        f.check_known(_FAULT_FIELDS)
        kind = f.string("kind", choices=FAULT_KINDS)   # proto/fault_kinds.py: the registry of kinds
        extra = {spec.name: f.numbers(spec.name, len(spec.components), spec.default, components=spec.components,
                                      lo=spec.minimum)
                 for spec in FAULT_KIND_BY_NAME[kind].fields}   # the kind's own fields; the others keep the default
        faults.append(FaultEvent(f.number("time_s", lo=0.0, hi=duration), kind, f.number("duration_s", positive=True),
                                 **extra))

    return Scenario(
        name=name, duration_s=duration, evaluation_start_s=eval_start, controller=controller,
        eta0_deg=eta0, speed_ft_s=speed, altitude_ft=alt, alpha_deg=alpha,
        actuator_tau_s=taus, position_limit_rad=pos_lim, rate_limit_rad_s=rate_lim,
        uncertainty_theta_p_t=theta, uncertainty_lambda=lam, uncertainty_scale=scale,
        noise_std=noise, bias=bias, noise_seed=seed, control_rate_hz=rate, internal_step_s=internal,
        commands=tuple(commands), faults=tuple(faults), gust=gust, source=source,
        description=str(sc.raw("description", "")), sensor_latency_s=latency, actuator_model=actuator_model,
        adaptation=adaptation,
    )


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        with path.open("rb") as f:
            table = tomllib.load(f)
    except FileNotFoundError as exc:
        raise ScenarioError(f"{path}: the scenario file does not exist") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: the scenario file is not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:   # tomllib decodes the bytes itself: not a TOMLDecodeError
        raise ScenarioError(f"{path}: the scenario file is not valid TOML: not UTF-8 text ({exc})") from exc
    return parse_scenario(table, str(path))


# --- Writing a scenario back to TOML --------------------------------------------------------------------------------

_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
_TOML_INT_MAX = 2**63 - 1   # TOML integers are 64-bit signed


def _toml_string(value: object, where: str) -> str:
    """``value`` as a TOML basic string, ASCII only (everything else escaped); a lone surrogate is no
    Unicode scalar value and has no TOML spelling."""
    if not isinstance(value, str):
        raise ScenarioError(f"{where} must be a string, got {value!r}")
    out = []
    for ch in value:
        code = ord(ch)
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif 0x20 <= code < 0x7F:
            out.append(ch)
        elif 0xD800 <= code <= 0xDFFF:
            raise ScenarioError(f"{where} contains a lone surrogate (U+{code:04X}): not representable in TOML")
        elif code <= 0xFFFF:
            out.append(f"\\u{code:04X}")
        else:
            out.append(f"\\U{code:08X}")
    return '"' + "".join(out) + '"'


def _toml_float(value: object, where: str) -> str:
    """A finite number as the shortest TOML float that reads back as the same double (repr)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where} must be a number, got {value!r}")
    try:
        x = float(value)
    except OverflowError:
        raise ScenarioError(f"{where} must be a finite number, got {value!r}") from None
    if not math.isfinite(x):
        raise ScenarioError(f"{where} must be a finite number, got {value!r}")
    return repr(x)


def _toml_array(values: object, where: str) -> str:
    """A (nested) sequence of numbers as a TOML array of floats."""
    if isinstance(values, (list, tuple)):
        return "[" + ", ".join(_toml_array(v, f"{where}[{i}]") for i, v in enumerate(values)) + "]"
    return _toml_float(values, where)


def _in_unit(wire: object, to_wire, where: str, unit: str, lo: float | None = None, hi: float | None = None,
             positive: bool = False) -> float:
    """The value x in the file's unit whose conversion ``to_wire(x)`` (what the loader does) is ``wire`` bit
    for bit, within the loader's limits; the shortest-written of the few doubles next to wire / scale. A
    rad value that is the conversion of no double (the deg -> rad product skips some doubles) raises."""
    text = _toml_float(wire, where)
    w = float(text)
    x0 = w / to_wire(1.0)
    if not math.isfinite(x0):
        raise ScenarioError(f"{where}: {w!r} in model units is out of range in {unit}")
    candidates, up, down = [x0], x0, x0
    for _ in range(8):   # the preimage of w is within ~2 ulps of x0; nearest first
        up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
        candidates += [up, down]
    matches = [x for x in candidates if math.isfinite(x) and to_wire(x).hex() == w.hex()
               and (lo is None or x >= lo) and (hi is None or x <= hi) and (not positive or x > 0)]
    if not matches:
        raise ScenarioError(f"{where}: {w!r} in model units is the conversion of no value in {unit} "
                            f"within the loader's limits: a scenario file cannot give it exactly")
    return min(matches, key=lambda x: len(repr(x)))   # min is stable: ties keep the one nearest x0


def _same(a: object, b: object) -> bool:
    """Equal field values, floats bit for bit (an int equals its float; a list the tuple of its items)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    numbers = (int, float)
    if (isinstance(a, float) or isinstance(b, float)) and isinstance(a, numbers) and isinstance(b, numbers) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        try:
            return float(a).hex() == float(b).hex()
        except OverflowError:
            return False
    if isinstance(a, (CommandEvent, FaultEvent, GustSpec)) and type(a) is type(b):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
    return type(a) is type(b) and a == b


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario-file TOML text of a loaded (possibly overridden) scenario, in the explicit form, such
    that ``parse_scenario(tomllib.loads(text), scenario.source)`` equals ``scenario``, floats bit for bit
    (spec sitl.md, "Scenarios and the launcher": a campaign writes the scenario with its overrides -
    uncertainty, gust, noise, controller, actuator tau - to the file the SITL processes load).

    Model units go back to the file's units (rad -> deg for the actuator limits and the eta, eta-rate and
    surface-limit commands) as the double that the loader converts to exactly the stored one. The text is
    parsed back before it is returned: a scenario the file format cannot carry (invalid values, a non-empty
    ``extra``, a rad value that is the conversion of no deg value, fault effectiveness on a fault other than
    actuator_degradation, a seed beyond TOML's 64-bit integers) raises ``ScenarioError`` (a ``ValueError``)
    naming the field; nothing is written approximately. ``source`` is not written: the loader sets it."""
    s = scenario
    if s.extra:
        raise ScenarioError(f"extra: {sorted(map(str, s.extra))} cannot be written: parse_scenario never fills "
                            "Scenario.extra from a file")
    seed = s.noise_seed
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= _TOML_INT_MAX:
        raise ScenarioError(f"sensors.seed must be an integer in [0, 2**63 - 1] (a TOML integer), got {seed!r}")
    f, a = _toml_float, _toml_array
    lines = ["# Written by proto.scenario.scenario_to_toml (file units: deg, s, ft/s^2).",
             "[scenario]",
             f"name = {_toml_string(s.name, 'scenario.name')}",
             f"description = {_toml_string(s.description, 'scenario.description')}",
             f"duration_s = {f(s.duration_s, 'scenario.duration_s')}",
             f"evaluation_start_s = {f(s.evaluation_start_s, 'scenario.evaluation_start_s')}",
             f"controller = {_toml_string(s.controller, 'scenario.controller')}",
             "",
             "[trim]",
             f"eta_deg = {f(s.eta0_deg, 'trim.eta_deg')}",
             f"speed_ft_s = {f(s.speed_ft_s, 'trim.speed_ft_s')}",
             f"altitude_ft = {f(s.altitude_ft, 'trim.altitude_ft')}",
             f"alpha_deg = {f(s.alpha_deg, 'trim.alpha_deg')}",
             "",
             "[actuator]"]
    taus = s.actuator_tau_s
    if isinstance(taus, (list, tuple)) and len(taus) == 2 and _same(taus[0], taus[1]):
        lines.append(f"time_constant_s = {f(taus[0], 'actuator.time_constant_s')}")
    else:
        lines.append(f"time_constant_s = {a(taus, 'actuator.time_constant_s')}")
    if s.position_limit_rad is not None:
        deg = _in_unit(s.position_limit_rad, math.radians, "actuator.position_limit_deg (position_limit_rad)",
                       "deg", positive=True)
        lines.append(f"position_limit_deg = {deg!r}")
    if s.rate_limit_rad_s is not None:
        deg = _in_unit(s.rate_limit_rad_s, math.radians, "actuator.rate_limit_deg_s (rate_limit_rad_s)",
                       "deg/s", positive=True)
        lines.append(f"rate_limit_deg_s = {deg!r}")
    lines += [f"model = {_toml_string(s.actuator_model, 'actuator.model')}",
              "",
              "[uncertainty]",
              f"theta_p = {a(s.uncertainty_theta_p_t, 'uncertainty.theta_p')}",
              f"lambda = {a(s.uncertainty_lambda, 'uncertainty.lambda')}",
              f"scale = {f(s.uncertainty_scale, 'uncertainty.scale')}",
              "",
              "[sensors]",
              f"noise_std = {a(s.noise_std, 'sensors.noise_std')}",
              f"bias = {a(s.bias, 'sensors.bias')}",
              f"seed = {seed}",
              f"latency_s = {f(s.sensor_latency_s, 'sensors.latency_s')}",
              "",
              "[simulation]",
              f"control_rate_hz = {f(s.control_rate_hz, 'simulation.control_rate_hz')}",
              f"internal_step_s = {f(s.internal_step_s, 'simulation.internal_step_s')}"]
    if s.gust is not None:
        lines += ["", "[gust]",
                  f"start_s = {f(s.gust.start_s, 'gust.start_s')}",
                  f"duration_s = {f(s.gust.duration_s, 'gust.duration_s')}",
                  f"amplitude_ft_s = {f(s.gust.amplitude_ft_s, 'gust.amplitude_ft_s')}"]
    if s.adaptation:
        lines += ["", "[adaptation]"]
        for name, value in s.adaptation:
            lines.append(f"{name} = " + (_toml_string(value, f"adaptation.{name}") if isinstance(value, str)
                                         else f(value, f"adaptation.{name}")))
    for i, ev in enumerate(s.commands):
        where = f"commands[{i}]"
        spec = CHANNEL_BY_NAME.get(ev.channel) if isinstance(ev.channel, str) else None
        if spec is None:
            raise ScenarioError(f"{where}.channel must be one of {', '.join(CHANNEL_BY_NAME)}, got {ev.channel!r}")
        key = f"{where}.{spec.scenario_key}"
        if spec.numeric:
            value = repr(_in_unit(ev.value, spec.to_wire, key, spec.unit or spec.wire_unit,
                                  lo=spec.minimum, hi=spec.maximum))
        else:
            value = _toml_string(ev.value, key)
        lines += ["", "[[commands]]", f"time_s = {f(ev.time_s, f'{where}.time_s')}", f"{spec.scenario_key} = {value}"]
    for i, fault in enumerate(s.faults):
        where = f"faults[{i}]"
        lines += ["", "[[faults]]", f"time_s = {f(fault.time_s, f'{where}.time_s')}",
                  f"kind = {_toml_string(fault.kind, f'{where}.kind')}",
                  f"duration_s = {f(fault.duration_s, f'{where}.duration_s')}"]
        known_kind = FAULT_KIND_BY_NAME.get(fault.kind)   # an unknown kind: the loader below refuses it
        taken = known_kind.field_names if known_kind is not None else ()
        for spec in EXTRA_FAULT_FIELDS:
            value = getattr(fault, spec.name)
            if spec.name in taken:
                lines.append(f"{spec.name} = {a(value, f'{where}.{spec.name}')}")
            elif not _same(value, spec.default):
                carriers = " or ".join(k.name for k in FAULT_KIND_REGISTRY if spec.name in k.field_names)
                raise ScenarioError(f"{where}.{spec.name} {value!r} cannot be written: only a fault of kind "
                                    f"{carriers} carries one (the loader gives {fault.kind} {spec.default!r})")
    text = "\n".join(lines) + "\n"

    back = _parse_table(tomllib.loads(text), s.source)   # an invalid scenario raises here, naming the field
    differ = [fl.name for fl in fields(Scenario) if fl.name != "source"
              and not _same(getattr(s, fl.name), getattr(back, fl.name))]
    if differ:
        raise ScenarioError(f"scenario field(s) {', '.join(differ)} do not survive the file format "
                            "(the loader gives back other values)")
    return text
