"""The simulator's Zenoh telemetry (docs/sitl-contracts.md; key expressions in ``proto/topics.py``):
plant truth on ``vfa/sim/truth`` every period, fault and run events on ``vfa/sim/event``, link
counters on ``vfa/sim/link``. Publishing never raises; lockstep publishes losslessly (a slow logger
holds simulation time, the log stays complete), real time drops (a deadline never waits).

``SimulatorTelemetry`` holds the publishers; ``truth_message`` builds the truth of one period from
the core's plant (``simulator.core``) and the link's answered sample (``simulator.link``).
"""

from __future__ import annotations

from typing import Any

import zenoh

from proto.aircraft_state import (
    INPUT_D_AC,
    INPUT_D_AO,
    INPUT_D_EC,
    INPUT_D_EO,
    INPUT_THRUST,
    PLANT_ACTUATOR_AO,
    PLANT_ACTUATOR_EC,
    SENSOR_AZ,
    STATE_SIZE,
)
from proto.generated import vfa_pb2
from proto.topics import SIM_EVENT_KEY, SIM_LINK_KEY, TOPIC_BY_KEY, TRUTH_KEY
from proto.zenoh_session import TopicPublisher
from simulator.plant import Plant

PROCESS_NAME = "vfa-sim"


class SimulatorTelemetry:
    """The simulator's Zenoh publishers (truth, events, link counters); publishing never raises."""

    def __init__(self, session: zenoh.Session, lossless: bool = False) -> None:
        """``lossless``: lockstep (TopicPublisher: a slow logger holds the run instead of losing samples)."""
        self.session = session
        self.truth = TopicPublisher(session, TOPIC_BY_KEY[TRUTH_KEY], lossless)
        self.events = TopicPublisher(session, TOPIC_BY_KEY[SIM_EVENT_KEY], lossless)
        self.link = TopicPublisher(session, TOPIC_BY_KEY[SIM_LINK_KEY], lossless)

    def event(self, sim_time_us: int, severity: int, code: str, text: str) -> None:
        """Publish one ``vfa.Event`` of the simulator process."""
        self.events.publish(vfa_pb2.Event(sim_time_us=sim_time_us, severity=severity, source=PROCESS_NAME,
                                          code=code, text=text))

    def close(self) -> None:
        """Undeclare the publishers and close the session."""
        for publisher in (self.truth, self.events, self.link):
            try:
                publisher.close()
            except Exception:  # noqa: BLE001 - closing must not fail the run
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass


def truth_message(plant: Plant, sim_time_us: int, sensor_seq: int, answered_sample_us: int,
                  active_faults: tuple[str, ...]) -> vfa_pb2.Truth:
    """The plant truth of one period: state, surfaces commanded / actual / effective, wind."""
    state = plant.state
    truth = vfa_pb2.Truth(sim_time_us=sim_time_us, az=plant.true_outputs()[SENSOR_AZ],
                          sensor_seq=sensor_seq, answered_sample_sim_time_us=answered_sample_us,
                          active_faults=active_faults)
    ps = truth.state
    ps.v, ps.alpha, ps.h, ps.theta, ps.q, ps.eta, ps.eta_dot = state[:STATE_SIZE]
    _fill_surfaces(truth.surfaces_commanded, plant.last_command)
    trim_input = plant.trim.input
    actual = plant.last_command
    _fill_surfaces(truth.surfaces_actual, (
        actual[INPUT_D_AC], float(trim_input[INPUT_D_AO]) + state[PLANT_ACTUATOR_AO],
        float(trim_input[INPUT_D_EC]) + state[PLANT_ACTUATOR_EC], actual[INPUT_D_EO], actual[INPUT_THRUST]))
    _fill_surfaces(truth.surfaces_effective, plant.effective_input(state))
    if plant.wind is not None:
        truth.wind.extend(plant.wind(plant.time_s))
    return truth


def _fill_surfaces(message: Any, values: tuple[float, ...]) -> None:
    message.d_ac, message.d_ao, message.d_ec, message.d_eo, message.thrust = (float(v) for v in values[:5])
