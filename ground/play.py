"""Playing a scenario's command sequence through the ground command path (Zenoh query
`vfa/fsw/cmd`): each command carries `apply_at_sim_time_us` = its scenario time, so the flight
software applies it at exactly that control step (in lockstep deterministically). Queue them before
the simulator starts the run. Used by `vfa-ground play`, the launcher and the compose setup."""

from __future__ import annotations

from proto.channels import CHANNEL_BY_NAME
from proto.generated import vfa_pb2
from proto.scenario import Scenario


def scenario_commands(scenario: Scenario, origin: str) -> list[vfa_pb2.Command]:
    """The scenario's [[commands]] as Command messages, in time order."""
    out = []
    for event in scenario.commands:
        command = vfa_pb2.Command(channel=event.channel, origin=origin,
                                  apply_at_sim_time_us=int(round(event.time_s * 1e6)))
        spec = CHANNEL_BY_NAME[event.channel]   # proto/channels.py: which field carries the channel
        setattr(command, spec.field, float(event.value) if spec.numeric else str(event.value))
        out.append(command)
    return out


def play_scenario_commands(session, scenario: Scenario, timeout_s: float, origin: str = "vfa-ground play"
                           ) -> list[vfa_pb2.CommandAck]:
    """Wait until the flight software answers status, send every command, return the acks; raises
    RuntimeError naming the first refused command (nothing after it is sent)."""
    from ground.command_client import query_status, send_command

    query_status(session, timeout_s=timeout_s)
    acks = []
    for command in scenario_commands(scenario, origin):
        ack = send_command(session, command, timeout_s=timeout_s)
        if not ack.accepted:
            raise RuntimeError(f"command {command.channel} at {command.apply_at_sim_time_us / 1e6:g} s refused: "
                               f"{ack.reason}")
        acks.append(ack)
    return acks
