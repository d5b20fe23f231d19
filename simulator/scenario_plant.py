"""The truth-model plant of a scenario (spec sitl.md, "Scenarios and the launcher"; vfa-model.md).

One place builds the plant from a scenario, so that the in-process loop (``sitl/run/inprocess.py``)
and the simulator process (``vfa-sim serve``) fly exactly the same plant: the trim of
``[trim]``, the true actuators of ``[actuator]``, the matched uncertainty of ``[uncertainty]``,
the sensor errors of ``[sensors]``, the internal step of ``[simulation]`` and the gust of
``[gust]``.
"""

from __future__ import annotations

from proto.engines import DEFAULT_ENGINE
from proto.scenario import Scenario
from simulator.gust import OneMinusCosineGust
from simulator.plant import (
    ActuatorConfig,
    LinearPlant,
    Plant,
    PlantConfig,
    SensorConfig,
    UncertaintyConfig,
    WindFunction,
)
from simulator.trim import trim


def gust_function(scenario: Scenario) -> WindFunction | None:
    """The scenario's gust (:class:`OneMinusCosineGust`), or None."""
    gust = scenario.gust
    if gust is None:
        return None
    return OneMinusCosineGust(gust.start_s, gust.duration_s, gust.amplitude_ft_s)


def build_plant(scenario: Scenario, actuator_tau_s: float | None = None, linear: bool = False,
                engine: str = DEFAULT_ENGINE) -> Plant:
    """The scenario's plant at its trim; ``actuator_tau_s`` overrides both true time constants;
    ``linear`` flies the linearized aircraft (:class:`simulator.plant.LinearPlant`, analysis only);
    ``engine`` "compiled" integrates through ``simulator.kernels`` (the same numbers)."""
    trim_point = trim(scenario.eta0_deg, scenario.speed_ft_s, scenario.altitude_ft, scenario.alpha_deg)
    taus = scenario.actuator_tau_s if actuator_tau_s is None else (actuator_tau_s, actuator_tau_s)
    config = PlantConfig(
        internal_step_s=scenario.internal_step_s,
        actuator=ActuatorConfig(time_constant_s=taus, position_limit_rad=scenario.position_limit_rad,
                                rate_limit_rad_s=scenario.rate_limit_rad_s, model=scenario.actuator_model),
        uncertainty=UncertaintyConfig(scenario.uncertainty_theta_p_t, scenario.uncertainty_lambda,
                                      scenario.uncertainty_scale),
        sensors=SensorConfig(scenario.noise_std, scenario.bias, scenario.noise_seed,
                             int(round(scenario.sensor_latency_s * scenario.control_rate_hz))),
    )
    return (LinearPlant if linear else Plant)(trim_point, config, gust_function(scenario), engine=engine)
