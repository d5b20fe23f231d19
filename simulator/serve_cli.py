"""`vfa-sim serve`: command line and wiring of the simulator process (spec sitl.md, "Processes";
process contract docs/sitl-processes.md). The process itself is ``simulator.serve``.

``simulator/cli.py`` adds the subcommand with ``add_serve_arguments`` and ``cmd_serve``; at import
time this module loads only the flag definitions (argparse, the Zenoh flags), so that the other
``vfa-sim`` subcommands do not load MAVLink, the plant or the process.

Exit codes (``proto.exit_codes``): 0 the run ended (duration reached, stopped by a signal, or the
flight software ended it: its POWEROFF heartbeat, then silence), 1 no flight software within
--connect-timeout, 2 bad input (including no signing key without --insecure), 4
(``EXIT_PEER_LOST``) the flight software, once heard, fell silent for --peer-timeout.
"""

from __future__ import annotations

import argparse

from proto.engines import DEFAULT_ENGINE
from proto.lockstep import DEFAULT_END_TIMEOUT_S, DEFAULT_PEER_TIMEOUT_S, DEFAULT_RESEND_TIMEOUT_S
from proto.mavlink_link import DEFAULT_SIMULATOR_UDP_PORT
from proto.process_bootstrap import ProcessBootstrap, number_argument
from proto.realtime import add_realtime_arguments, peak_rss_mb, realtime_request
from proto.zenoh_session import add_zenoh_arguments
from simulator.plant import PLANT_ENGINES

DEFAULT_LINK = f"udp:127.0.0.1:{DEFAULT_SIMULATOR_UDP_PORT}"
TOOL_NAME = "vfa-sim serve"   # the prefix of its stderr lines
SERVE_HELP = "run a scenario as the MAVLink server of the SITL"
SERVE_DESCRIPTION = "`vfa-sim serve`: the simulator process, MAVLink server of the SITL."


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``vfa-sim serve`` (docs/sitl-processes.md)."""
    parser.add_argument("--scenario", required=True, metavar="FILE", help="scenario TOML (scenarios/*.toml)")
    parser.add_argument("--link", default=DEFAULT_LINK, metavar="udp:HOST:PORT|tcp:HOST:PORT",
                        help=f"MAVLink address to serve on (default {DEFAULT_LINK})")
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="advance only when the flight software has answered the last sample (default)")
    clock.add_argument("--realtime", dest="lockstep", action="store_false", help="pace by the wall clock")
    parser.add_argument("--speedup", type=number_argument("--speedup"), default=None, metavar="X",
                        help="real time: simulation seconds per wall second (default 1); "
                             "lockstep: never run faster than X (default: as fast as possible)")
    parser.add_argument("--actuator-tau", type=number_argument("--actuator-tau"), default=None, metavar="S",
                        help="true actuator time constant for d_ao and d_ec, overriding the scenario (s)")
    parser.add_argument("--resend-timeout", type=number_argument("--resend-timeout"), default=DEFAULT_RESEND_TIMEOUT_S,
                        metavar="S", help=f"lockstep: re-send an unanswered sample after S s "
                                          f"(default {DEFAULT_RESEND_TIMEOUT_S:g})")
    parser.add_argument("--connect-timeout", type=number_argument("--connect-timeout"), default=None, metavar="S",
                        help="give up (exit 1) if no flight software is heard within S s (default: wait)")
    parser.add_argument("--end-timeout", type=number_argument("--end-timeout"), default=DEFAULT_END_TIMEOUT_S,
                        metavar="S", help="how long to wait for the answer to the final sample "
                                          f"(default {DEFAULT_END_TIMEOUT_S:g})")
    parser.add_argument("--peer-timeout", type=number_argument("--peer-timeout"), default=DEFAULT_PEER_TIMEOUT_S,
                        metavar="S", help="once heard, the flight software silent for S s ends the run, exit 4 "
                                          f"(default {DEFAULT_PEER_TIMEOUT_S:g})")
    parser.add_argument("--insecure", action="store_true",
                        help="permit an unsigned MAVLink link when no VFA_MAVLINK_KEY / VFA_MAVLINK_KEY_FILE is "
                             "given (warns; default: refuse to start) and an unauthenticated Zenoh session")
    parser.add_argument("--engine", choices=PLANT_ENGINES, default=DEFAULT_ENGINE,
                        help="the plant's integration: the compiled kernels (default; numba, cached on disk) or the "
                        "pure-Python reference, the same numbers (tests/test_sitl_kernels.py)")
    parser.add_argument("--summary-json", default=None, metavar="FILE", help="write the end-of-run record here")
    add_realtime_arguments(parser, "vfa-sim serve")
    add_zenoh_arguments(parser)


def cmd_serve(args: argparse.Namespace) -> int:
    """``vfa-sim serve`` (exit codes in the module docstring; start-up and exit ``proto.process_bootstrap``)."""
    from proto.zenoh_session import Role

    bootstrap = ProcessBootstrap(TOOL_NAME, Role.SIM)
    return bootstrap.run(lambda: _serve(bootstrap, args))


def _serve(bootstrap: ProcessBootstrap, args: argparse.Namespace) -> int:
    from proto import mavlink_link
    from proto.mavlink_endpoint import LinkAddressError, MavlinkEndpoint, parse_link_address
    from proto.scenario import ScenarioError, load_scenario
    from simulator.serve import (
        ServeConfigError,
        ServeOptions,
        SimulatorProcess,
        SimulatorTelemetry,
        check_lockstep_faults,
        control_period_us,
    )

    with bootstrap.refusing(ScenarioError, LinkAddressError, ServeConfigError, *bootstrap.credential_errors):
        scenario = load_scenario(args.scenario)
        link = parse_link_address(args.link)
        options = ServeOptions(link=link, lockstep=args.lockstep, speedup=args.speedup,
                               actuator_tau_s=args.actuator_tau, resend_timeout_s=args.resend_timeout,
                               connect_timeout_s=args.connect_timeout, end_timeout_s=args.end_timeout,
                               peer_timeout_s=args.peer_timeout, summary_json=args.summary_json,
                               engine=args.engine)
        if options.lockstep:
            check_lockstep_faults(scenario, control_period_us(scenario))
        else:
            control_period_us(scenario)
        signing_key = bootstrap.signing_key(args.insecure)
        zenoh_settings = bootstrap.zenoh_settings(args)
    bootstrap.warn_unsecured(signing_key, zenoh_settings)
    try:
        endpoint = MavlinkEndpoint(link, serve=True, own_component_id=mavlink_link.SIMULATOR_COMPONENT_ID,
                                   peer_component_id=mavlink_link.FSW_COMPONENT_ID, signing_key=signing_key,
                                   signing_link_id=mavlink_link.SIMULATOR_SIGNING_LINK_ID)
    except OSError as error:
        raise bootstrap.refuse(f"--link {link}: cannot serve there: {error}") from None
    session = bootstrap.open_session(zenoh_settings, endpoint.close)
    telemetry = SimulatorTelemetry(session, lossless=options.lockstep)
    try:
        process = SimulatorProcess(scenario, options, endpoint, telemetry)
    except ValueError as error:  # trim or plant configuration of the scenario
        raise bootstrap.refuse(f"scenario {args.scenario}: {error}", telemetry.close, endpoint.close) from None
    if not options.lockstep:   # pinned, with cores to spare, to the second CPU from the end (the fsw: the last)
        process.realtime_request = realtime_request(args, pin_cpu_from_end=2)
    try:
        with bootstrap.stopping_on_signals(process.request_stop):
            summary = process.run()
            process.gc_control.stop()   # whichever way the real-time loop ended
            summary["realtime"] = process.realtime.to_dict() if process.realtime is not None else None
            summary["gc"] = process.gc_control.summary()
            summary["peak_rss_mb"] = peak_rss_mb()
    finally:
        telemetry.close()
        endpoint.close()
    return bootstrap.finish(summary, options.summary_json, process)
