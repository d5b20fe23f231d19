"""`vfa-fsw run`: command line and wiring of the flight-software process (spec sitl.md, "Processes";
process contract docs/sitl-processes.md). The loop itself is ``fsw.flight_software``.

``fsw/cli.py`` registers the subcommand as one ``SUBCOMMANDS`` entry (``RUN_HELP``,
``add_run_arguments``, ``run_command``); at import time this module loads only the flag
definitions (argparse, the Zenoh flags, the run defaults), so that the other ``vfa-fsw``
subcommands do not load MAVLink, the controller or the process.

Exit codes (``proto.exit_codes``): 0 the run ended (the simulator ended it, ``--duration``,
SIGTERM/SIGINT); 1 the simulator was never heard (``--connect-timeout``); 2 bad input: gain table
(the loader's message, naming the field), flags, signing key (none given without ``--insecure``),
Zenoh settings, or a simulator with another control rate or clock; 4 (``EXIT_PEER_LOST``) the
simulator, once heard, fell silent for ``--peer-timeout`` (docs/sitl-processes.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

from fsw.run_config import (
    DEFAULT_CONTROLLER,
    DEFAULT_ENGINE,
    DEFAULT_FAILSAFE_PERIODS,
    DEFAULT_RATE_HZ,
    ENGINES,
    resolve_rate_hz,
)
from proto.channels import CONTROLLER_MODES
from proto.lockstep import DEFAULT_PEER_TIMEOUT_S
from proto.process_bootstrap import ProcessBootstrap, number_argument
from proto.realtime import add_realtime_arguments, realtime_request
from proto.zenoh_session import add_zenoh_arguments

TOOL_NAME = "vfa-fsw run"   # the prefix of its stderr lines
RUN_HELP = "fly the controller against the simulator (SITL flight-software process)"


def _periods(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--failsafe-periods: expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"--failsafe-periods: expected >= 1, got {value}")
    return value


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``vfa-fsw run`` (docs/sitl-processes.md)."""
    parser.add_argument("--gains", required=True, metavar="FILE", help="gain table (vfa-fsw design --out FILE)")
    parser.add_argument("--link", required=True, metavar="udp:HOST:PORT|tcp:HOST:PORT",
                        help="the simulator's MAVLink address")
    parser.add_argument("--bind", default=None, metavar="HOST:PORT",
                        help="UDP: local address to receive on (default: an ephemeral port)")
    parser.add_argument("--rate", type=number_argument("--rate"), default=None, metavar="HZ",
                        help=f"control rate (default: the --scenario's simulation.control_rate_hz, else "
                             f"{DEFAULT_RATE_HZ:g}); must match the simulator's")
    parser.add_argument("--scenario", default=None, metavar="FILE",
                        help="the scenario the simulator flies: the control rate is its simulation.control_rate_hz")
    parser.add_argument("--controller", choices=CONTROLLER_MODES, default=DEFAULT_CONTROLLER,
                        help=f"initial controller mode (default {DEFAULT_CONTROLLER})")
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep",
                       help="step once per received sample (refuse a real-time simulator)")
    clock.add_argument("--realtime", dest="clock", action="store_const", const="realtime",
                       help="run on the wall clock with the newest sample (refuse a lockstep simulator)")
    parser.set_defaults(clock="auto")
    parser.add_argument("--duration", type=number_argument("--duration"), default=None, metavar="S",
                        help="stop after S s of simulation time (default: when the simulator ends the run)")
    parser.add_argument("--failsafe-periods", type=_periods, default=DEFAULT_FAILSAFE_PERIODS, metavar="N",
                        help=f"failsafe after N control periods without a sample (default {DEFAULT_FAILSAFE_PERIODS})")
    parser.add_argument("--az-cmd", type=number_argument("--az-cmd", positive=False), default=0.0, metavar="FT_S2",
                        help="initial A_z command (ft/s^2, default 0)")
    parser.add_argument("--eta-cmd", type=number_argument("--eta-cmd", positive=False), default=None, metavar="DEG",
                        help="initial dihedral command (deg, default: the first measured eta)")
    parser.add_argument("--connect-timeout", type=number_argument("--connect-timeout"), default=None, metavar="S",
                        help="exit 1 if no simulator is heard within S s (default: wait)")
    parser.add_argument("--peer-timeout", dest="peer_timeout", type=number_argument("--peer-timeout"),
                        default=DEFAULT_PEER_TIMEOUT_S, metavar="S",
                        help="once heard, the simulator silent for S s: failsafe, then exit 4 "
                             f"(default {DEFAULT_PEER_TIMEOUT_S:g})")
    parser.add_argument("--link-timeout", dest="peer_timeout", type=number_argument("--link-timeout"),
                        metavar="S", help="deprecated alias of --peer-timeout")
    parser.add_argument("--insecure", action="store_true",
                        help="permit an unsigned MAVLink link when no VFA_MAVLINK_KEY / VFA_MAVLINK_KEY_FILE is "
                             "given (warns; default: refuse to start) and an unauthenticated Zenoh session")
    parser.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                        help="the controller step: the compiled kernel (default; numba, cached on disk) or the "
                        "pure-Python reference, the same numbers (tests/test_sitl_kernels.py)")
    parser.add_argument("--adaptation", action="append", default=[], metavar="KEY=VALUE",
                        help="override one of the gain table's adaptation parameters (repeatable; "
                        "proto/adaptation.py: gamma_lambda, gamma_psi, gamma_m, rd1_gamma_lambda, rd1_gamma_psi, "
                        "lambda_max, psi_max, modification, sigma, sigma_lambda, dead_zone, gamma_scale); "
                        "the launcher passes a scenario's [adaptation] table this way")
    parser.add_argument("--summary-json", default=None, metavar="FILE", help="write the end-of-run counters here")
    parser.add_argument("--gcs", default=None, metavar="udp:HOST:PORT",
                        help="also a MAVLink ground-station endpoint: telemetry to HOST:PORT (QGroundControl, "
                        "MAVProxy), parameter commands back when signed with VFA_GCS_MAVLINK_KEY; without the key "
                        "telemetry only (docs/ground-station.md)")
    parser.add_argument("--gcs-unsigned-loopback-commands", action="store_true",
                        help="with --gcs and no VFA_GCS_MAVLINK_KEY: accept unsigned parameter commands from loopback "
                        "addresses (warns: every process on this machine can then command; default: refused)")
    add_realtime_arguments(parser, "vfa-fsw run")
    add_zenoh_arguments(parser)


def _parse_bind(text: str) -> tuple[str, int]:
    from fsw.run_config import RunConfigError

    host, _, port = text.rpartition(":")
    try:
        return host or "0.0.0.0", int(port)
    except ValueError:
        raise RunConfigError(f"--bind: expected HOST:PORT, got {text!r}") from None


def _adaptation_override(texts: list[str]) -> tuple:
    """The ``--adaptation KEY=VALUE`` list as a validated override (RunConfigError naming the value)."""
    from fsw.run_config import RunConfigError
    from proto.adaptation import AdaptationError, parse_override_arg, parse_overrides

    try:
        return parse_overrides([parse_override_arg(text) for text in texts], "--adaptation")
    except AdaptationError as error:
        raise RunConfigError(str(error)) from None


def run_command(args: argparse.Namespace) -> int:
    """``vfa-fsw run`` (exit codes in the module docstring; start-up and exit ``proto.process_bootstrap``)."""
    from proto.zenoh_session import Role

    bootstrap = ProcessBootstrap(TOOL_NAME, Role.FSW)
    return bootstrap.run(lambda: _run(bootstrap, args))


def _run(bootstrap: ProcessBootstrap, args: argparse.Namespace) -> int:
    from fsw.flight_software import FlightSoftwareProcess
    from fsw.gain_table import GainTableError, load_gain_table
    from fsw.gcs import (
        UNSIGNED_LOOPBACK_IGNORED,
        UNSIGNED_LOOPBACK_OPTION,
        UNSIGNED_LOOPBACK_WARNING,
        UNSIGNED_WARNING,
        GcsLink,
        gcs_signing_key_from_env,
        parse_gcs_address,
    )
    from fsw.run_config import RunConfigError, RunOptions, control_period_us
    from proto import mavlink_link
    from proto.channels import CHANNEL_AZ, CHANNEL_ETA, DEFAULT_COMMAND_LIMITS
    from proto.mavlink_endpoint import LinkAddressError, MavlinkEndpoint, parse_link_address

    with bootstrap.refusing(GainTableError, prefix="--gains: "):
        table = load_gain_table(args.gains)  # validated: version, hash, shapes, certificates
        points = list(table.points)
    with bootstrap.refusing(LinkAddressError, RunConfigError, *bootstrap.credential_errors):
        link = parse_link_address(args.link)
        bind = _parse_bind(args.bind) if args.bind else None
        rate_hz = resolve_rate_hz(args.rate, args.scenario)
        control_period_us(rate_hz)
        eta_min, eta_max = DEFAULT_COMMAND_LIMITS.of(CHANNEL_ETA)
        az_min, az_max = DEFAULT_COMMAND_LIMITS.of(CHANNEL_AZ)
        if args.eta_cmd is not None and not eta_min <= args.eta_cmd <= eta_max:
            raise RunConfigError(f"--eta-cmd: {args.eta_cmd:g} deg outside [{eta_min:g}, {eta_max:g}] deg")
        if not az_min <= args.az_cmd <= az_max:
            raise RunConfigError(f"--az-cmd: {args.az_cmd:g} ft/s^2 outside [{az_min:g}, {az_max:g}] ft/s^2")
        options = RunOptions(link=link, bind=bind, rate_hz=rate_hz, controller=args.controller, clock=args.clock,
                             duration_s=args.duration, failsafe_periods=args.failsafe_periods,
                             az_cmd_ft_s2=args.az_cmd,
                             eta_cmd_rad=None if args.eta_cmd is None else math.radians(args.eta_cmd),
                             connect_timeout_s=args.connect_timeout, peer_timeout_s=args.peer_timeout,
                             summary_json=args.summary_json, engine=args.engine,
                             adaptation=_adaptation_override(args.adaptation))
        signing_key = bootstrap.signing_key(args.insecure)
        gcs_address = parse_gcs_address(args.gcs) if args.gcs else None
        if args.gcs_unsigned_loopback_commands and gcs_address is None:
            raise RunConfigError(f"{UNSIGNED_LOOPBACK_OPTION}: needs --gcs udp:HOST:PORT")
        gcs_key = gcs_signing_key_from_env() if args.gcs else None
        zenoh_settings = bootstrap.zenoh_settings(args)
        options = dataclasses.replace(options, zenoh_namespace=zenoh_settings.namespace)
    bootstrap.warn_unsecured(signing_key, zenoh_settings)
    try:
        endpoint = MavlinkEndpoint(link, serve=False, own_component_id=mavlink_link.FSW_COMPONENT_ID,
                                   peer_component_id=mavlink_link.SIMULATOR_COMPONENT_ID, signing_key=signing_key,
                                   signing_link_id=mavlink_link.FSW_SIGNING_LINK_ID, bind=bind)
    except OSError as error:
        raise bootstrap.refuse(f"--bind {args.bind or '(ephemeral)'}: cannot open the link socket: {error}") from None
    session = bootstrap.open_session(zenoh_settings, endpoint.close)
    try:
        gcs = None if gcs_address is None else GcsLink(gcs_address, gcs_key, args.gcs_unsigned_loopback_commands)
    except OSError as error:   # the host does not resolve, no socket
        raise bootstrap.refuse(f"--gcs {args.gcs}: cannot open the ground-station socket: {error}",
                               session.close, endpoint.close) from None
    if gcs is not None and args.gcs_unsigned_loopback_commands:   # issue 25, item 1: who can command through it
        print(f"{TOOL_NAME}: {UNSIGNED_LOOPBACK_WARNING if gcs_key is None else UNSIGNED_LOOPBACK_IGNORED}",
              file=sys.stderr)
    elif gcs is not None and gcs_key is None:
        print(f"{TOOL_NAME}: {UNSIGNED_WARNING}", file=sys.stderr)
    try:
        process = FlightSoftwareProcess(points, table.content_sha256, options, endpoint, session,
                                        realtime=realtime_request(args), gcs=gcs)
    except ValueError as error:  # RunConfigError, or the controller refusing its configuration
        raise bootstrap.refuse(str(error), session.close, endpoint.close,
                               *(() if gcs is None else (gcs.close,))) from None
    try:
        # RunConfigError: the simulator's VFA_SIM_CONFIG does not match this flight software (refused
        # once the handlers are restored and the sockets closed)
        with bootstrap.refusing(RunConfigError), bootstrap.stopping_on_signals(process.request_stop):
            summary = process.run()
    finally:
        process.close()   # and the ground-station socket
        endpoint.close()
    return bootstrap.finish(summary, options.summary_json, process)
