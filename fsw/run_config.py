"""How a flight-software run is configured (``vfa-fsw run`` flags): the options, their defaults, the
control period, and what the simulator said about itself. Imported by the command line
(``fsw.process``), the process (``fsw.flight_software``) and the core (``fsw.core``); the controller
(``fsw.control.flight_controller``) takes its defaults and engine names from here, so this module loads
only ``proto.lockstep`` (not MAVLink, not the controller: ``fsw.process`` imports it to define the flags)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from proto.engines import DEFAULT_ENGINE, ENGINES  # noqa: F401  (vfa-fsw's flags read them from here)
from proto.lockstep import DEFAULT_PEER_TIMEOUT_S, ControlPeriodError
from proto.lockstep import control_period_us as _whole_period_us

if TYPE_CHECKING:
    from proto.mavlink_endpoint import LinkAddress

DEFAULT_RATE_HZ = 100.0
DEFAULT_FAILSAFE_PERIODS = 5
DEFAULT_CONTROLLER = "rd2"
# How the controller step is computed (the numbers are the same): proto.engines, the one list and default.


class RunConfigError(ValueError):
    """Bad input to ``vfa-fsw run`` or a simulator it cannot fly with; names the option or field."""


@dataclass(frozen=True)
class RunOptions:
    """How the flight-software process runs (the ``run`` flags)."""

    link: LinkAddress
    bind: tuple[str, int] | None = None
    rate_hz: float = DEFAULT_RATE_HZ
    controller: str = DEFAULT_CONTROLLER
    clock: str = "auto"
    duration_s: float | None = None
    failsafe_periods: int = DEFAULT_FAILSAFE_PERIODS
    az_cmd_ft_s2: float = 0.0
    eta_cmd_rad: float | None = None           # None: the first measured eta
    connect_timeout_s: float | None = None
    peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S  # once heard, the simulator silent this long: peer lost
    summary_json: str | None = None
    zenoh_namespace: str | None = None         # the session's key namespace, announced in vfa.Status
    engine: str = DEFAULT_ENGINE               # the controller step: one of ENGINES
    # --adaptation KEY=VALUE: overrides of the gain table's adaptation parameters (proto.adaptation)
    adaptation: tuple = ()


def control_period_us(rate_hz: float) -> int:
    """The control period of ``rate_hz`` in whole microseconds; ``RunConfigError`` if it is not whole."""
    try:
        return _whole_period_us(rate_hz, "--rate")
    except ControlPeriodError as error:
        raise RunConfigError(str(error)) from None


def resolve_rate_hz(rate_hz: float | None, scenario_path: str | None) -> float:
    """The control rate of a run (project issue 26, item 1): ``--rate`` if given, else the ``--scenario``'s
    ``simulation.control_rate_hz`` (the rate the simulator of that scenario samples at), else
    DEFAULT_RATE_HZ. Both given and different: ``RunConfigError`` naming both."""
    if scenario_path is None:
        return DEFAULT_RATE_HZ if rate_hz is None else rate_hz
    from proto.scenario import ScenarioError, load_scenario  # only when asked: the flags load no scenario code

    try:
        scenario_rate_hz = load_scenario(scenario_path).control_rate_hz
    except ScenarioError as error:
        raise RunConfigError(f"--scenario: {error}") from None
    except OSError as error:   # a directory, no permission: load_scenario names only a missing file
        raise RunConfigError(f"--scenario: {scenario_path}: {error.strerror or error}") from None
    if rate_hz is not None and rate_hz != scenario_rate_hz:
        raise RunConfigError(f"--rate: {rate_hz:g} Hz, but --scenario {scenario_path} flies at {scenario_rate_hz:g} Hz "
                             "(simulation.control_rate_hz); give one or make them agree")
    return scenario_rate_hz


@dataclass(frozen=True)
class SimulatorConfig:
    """What the simulator said in VFA_SIM_CONFIG."""

    sample_period_us: int
    speedup: float
    lockstep: bool
    scenario: str

    def describe(self) -> str:
        return (f"{self.sample_period_us} us, "
                f"{'lockstep' if self.lockstep else f'real time x{self.speedup:g}'}")


def check_simulator_config(config: SimulatorConfig, options: RunOptions, period_us: int) -> None:
    """Refuse a simulator with another control period, or another clock than ``--lockstep`` /
    ``--realtime`` asked for (``RunConfigError``, exit 2)."""
    if config.sample_period_us != period_us:
        raise RunConfigError(
            f"--rate: the simulator samples every {config.sample_period_us} us "
            f"({1e6 / max(config.sample_period_us, 1):g} Hz), this flight software runs at "
            f"{options.rate_hz:g} Hz ({period_us} us); start both with the same rate")
    if options.clock != "auto" and config.lockstep != (options.clock == "lockstep"):
        raise RunConfigError(f"--{options.clock}: the simulator runs in "
                             f"{'lockstep' if config.lockstep else 'real time'}; start both with the same "
                             "clock (or leave the flight software's clock to auto)")
