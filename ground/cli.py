"""`vfa-ground`: the ground station command line (logger, commands, status, plots).

Subcommands::

    vfa-ground log --out DIR                      Zenoh vfa/** -> DIR/vfa-<time>-<pid>.mcap
    vfa-ground live [--port 8765]                 Zenoh vfa/** -> Foxglove WebSocket server (docs/foxglove.md)
    vfa-ground step az VALUE [--json]             A_z command, ft/s^2 (deviation from trim)
    vfa-ground step eta VALUE_DEG [--json]        dihedral command, deg (sent in rad)
    vfa-ground mode baseline|rd1|rd2 [--json]     controller mode
    vfa-ground adaptation freeze|resume [--json]  adaptation freeze / resume
    vfa-ground status [--json]                    flight-software status
    vfa-ground echo KEY [--count N] [--json]      print decoded samples of a key expression
    vfa-ground plot LOG.mcap -o FILE.png          Fig. 1/2 style plot of a log
    vfa-ground recover LOG.mcap [-o OUT.mcap]     a finished MCAP from a log whose writer was killed
    vfa-ground play SCENARIO.toml [--json]        queue the scenario's commands (timed by sim time)
    vfa-ground pending [--json]                   commands accepted, not yet applied (A_z ft/s^2, eta deg, times s)
    vfa-ground cancel ID|--all [--json]           remove one pending command (its id) or all of them

Commands are validated by the flight software (``fsw/command_queue.py``) against the limits of
``proto/channels.py``; this CLI does not second-guess them. Output: an accepted command prints
``{"accepted": true, ...}`` with the simulation time it takes effect, a rejected one
``{"accepted": false, "reason": ...}``.

``pending`` and ``cancel`` (issue 25, item 4) list and remove what the flight software holds for
later steps (queries ``vfa/fsw/pending`` and ``vfa/fsw/cancel``, the ACL's ground role only): the
refusal of a full queue names them. ``cancel`` takes exactly one of ID and ``--all`` (else, or an
ID that is not an integer from 1, one line and exit 2); an ID that is not pending is refused by the
flight software (exit 1, the reason says whether it was never accepted or already applied or
cancelled). ``cancel --all`` with nothing pending is accepted and removes nothing.

The session options ``--env FILE`` (a session's ground.env), ``--insecure`` and ``--zenoh-*`` may be
given before or after the subcommand (``vfa-ground --env DIR/ground.env status`` and ``vfa-ground
status --env DIR/ground.env``; issue 25, item 5). Errors (issue 25, item 3): every bad argument is
one line on stderr and exit 2, found before a Zenoh session is opened (``--at`` within the range of
``Command.apply_at_sim_time_us``, a uint64 of us; key expressions by Zenoh's parser; timeouts, counts
and durations finite and positive); a numeric VALUE may be negative (``step az -1``, ``-1e3``,
``-inf``; a non-finite one is refused by the flight software, naming the value). A session that
cannot be opened says why (``no router at tcp/HOST:PORT``, ``authentication refused for user X at
ADDRESS``; ``proto.zenoh_session.open_session``); a query nobody answers names the namespace tried.
``status`` prints every field with its unit (``ground/status_text.py``). An unexpected exception
(a bug) is one line too, ``vfa-ground SUBCOMMAND: error: internal error (TYPE: ...)``, exit 1.

Exit codes: 0 accepted / answered; 1 rejected, nothing to recover, or an internal error; 2 bad usage
or configuration; 3 no answer (flight software not running or not reachable) or Zenoh unavailable
(no router, authentication refused); 130 interrupted (Ctrl-C).

This module is the parser and the dispatch, and the subcommands that read Zenoh or files (``log``,
``live``, ``echo``, ``plot``, ``recover``); the command and query subcommands are
``ground.command_cli``, the ``--env`` file ``ground.env_file``, and what every subcommand that opens a
session shares (opening it, exit codes, SIGINT/SIGTERM) ``ground.cli_session``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from google.protobuf.message import DecodeError

from ground.cli_session import EXIT_REJECTED, message_to_dict, print_json, stop_on_signals, with_session
from ground.command_cli import run_adaptation, run_cancel, run_mode, run_pending, run_play, run_status, run_step
from ground.command_client import DEFAULT_TIMEOUT_S, NoAnswerError
from ground.live import DEFAULT_HOST, DEFAULT_PORT
from proto.channels import ADAPTATION_ACTIONS, CHANNELS, CONTROLLER_MODES
from proto.exit_codes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, path_error
from proto.topics import ALL_KEYS, topic_for_key
from proto.zenoh_session import (
    Role,
    ZenohSettings,
    ZenohSettingsError,
    add_zenoh_arguments,
    check_key_expr,
    zenoh_error_text,
)


def run_echo(args: argparse.Namespace) -> int:
    """``echo KEY``: print decoded samples of KEY until ``--count`` arrived (exit 0) or timeout (3)."""
    try:
        check_key_expr("KEY", args.key)
    except ZenohSettingsError as error:
        print(f"vfa-ground echo: {error}", file=sys.stderr)
        return EXIT_USAGE
    received: list[str] = []
    done = threading.Event()

    def on_sample(sample: Any) -> None:
        key = str(sample.key_expr)
        topic = topic_for_key(key)
        payload = sample.payload.to_bytes()
        document: dict[str, Any] = {"key": key}
        if topic is None:
            document["payload_bytes"] = len(payload)
        else:
            try:
                document.update(message_to_dict(topic.message_type.FromString(payload)))
            except DecodeError:
                document["undecodable_bytes"] = len(payload)
        received.append(json.dumps(document, sort_keys=True) if args.json else f"{key}: {document}")
        if len(received) >= args.count:
            done.set()

    def listen(session: Any, settings: ZenohSettings) -> int:
        subscriber = session.declare_subscriber(args.key, on_sample)
        try:
            arrived = done.wait(args.timeout)
        finally:
            subscriber.undeclare()
        for line in received[: args.count]:
            print(line)
        if not arrived:
            raise NoAnswerError(f"{len(received)} of {args.count} samples on {args.key} within {args.timeout:g} s "
                                f"({settings.describe()})")
        return EXIT_OK

    return with_session(args, Role.GROUND, listen)


# --- logger and plot -------------------------------------------------------------------------------

def run_log(args: argparse.Namespace) -> int:
    """``log --out DIR``: Zenoh -> MCAP until SIGINT/SIGTERM (or ``--duration``)."""
    from ground.live import LiveOptionsError, check_duration
    from ground.logger import ZenohMcapLogger

    if args.chunk_size <= 0:
        print(f"vfa-ground: --chunk-size: expected a positive number of bytes, got {args.chunk_size}",
              file=sys.stderr)
        return EXIT_USAGE
    if not 0 < args.flush_interval < math.inf:
        print(f"vfa-ground: --flush-interval: expected seconds > 0, got {args.flush_interval}", file=sys.stderr)
        return EXIT_USAGE
    try:   # issue 25, item 3: found before a session is opened
        check_key_expr("--key-expr", args.key_expr)
        check_duration(args.duration)
    except (ZenohSettingsError, LiveOptionsError) as error:
        print(f"vfa-ground: {error}", file=sys.stderr)
        return EXIT_USAGE
    if Path(args.out).exists() and not Path(args.out).is_dir():
        print(f"vfa-ground: --out {args.out}: not a directory", file=sys.stderr)
        return EXIT_USAGE
    stop = stop_on_signals()

    def log(session: Any, settings: ZenohSettings) -> int:
        logger = ZenohMcapLogger(session, Path(args.out), key_expr=args.key_expr, chunk_size=args.chunk_size,
                                 flush_interval_s=args.flush_interval, namespace=settings.namespace,
                                 zenoh_session=settings.describe())
        print(f"vfa-ground log: writing {logger.path} ({settings.describe()}, key {args.key_expr})",
              file=sys.stderr, flush=True)
        summary = logger.run(stop, duration_s=args.duration)
        print(f"vfa-ground log: closed {logger.path}: {summary['messages']} messages, "
              f"{summary['gaps']} sequence gaps ({summary['missing']} missing)", file=sys.stderr, flush=True)
        print_json(summary)
        return EXIT_OK

    return with_session(args, Role.LOGGER, log)


LIVE_UNDECLARE_TIMEOUT_S = 2.0


def run_live(args: argparse.Namespace) -> int:
    """``live``: Zenoh ``vfa/**`` -> a Foxglove WebSocket server until SIGINT/SIGTERM (or ``--duration``)."""
    import time

    from ground.live import (
        LiveBridge,
        LiveOptionsError,
        check_duration,
        check_port_file,
        serve_options,
        write_port_file,
    )

    try:
        options = serve_options(args.host, args.port, args.tls_cert, args.tls_key, insecure=args.insecure)
        check_duration(args.duration)
        check_port_file(args.port_file)
    except LiveOptionsError as error:
        print(f"vfa-ground live: {error}", file=sys.stderr)
        return EXIT_USAGE
    for warning in options.warnings:
        print(f"vfa-ground live: {warning}", file=sys.stderr, flush=True)
    stop = stop_on_signals()

    def serve(session: Any, settings: ZenohSettings) -> int:
        bridge = LiveBridge()
        try:
            server = bridge.start_server(options)
        except LiveOptionsError as error:
            print(f"vfa-ground live: {error}", file=sys.stderr)
            return EXIT_USAGE
        port = server.port
        stopped_by = "signal"
        subscriber = None
        try:
            subscriber = session.declare_subscriber(ALL_KEYS, bridge.on_sample)
            if args.port_file:
                write_port_file(Path(args.port_file), port)
            print(f"vfa-ground live: serving {options.url(port)} (Foxglove: open connection, Foxglove WebSocket)",
                  file=sys.stderr, flush=True)
            print(f"vfa-ground live: {len(bridge.channels)} channels from {ALL_KEYS} ({settings.describe()})",
                  file=sys.stderr, flush=True)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while not stop.wait(0.2):
                if deadline is not None and time.monotonic() >= deadline:
                    stopped_by = "duration"
                    break
        finally:
            bridge.stop()
            if subscriber is not None:   # undeclaring can block in zenoh-python (issue 10): bounded
                undeclare = threading.Thread(target=subscriber.undeclare, daemon=True)
                undeclare.start()
                undeclare.join(LIVE_UNDECLARE_TIMEOUT_S)
        summary = {"url": options.url(port), "host": options.host, "port": port, "tls": options.tls,
                   "namespace": settings.namespace, **bridge.summary(stopped_by)}
        ignored = sum(summary["unknown_keys"].values()) + sum(summary["undecodable"].values())
        print(f"vfa-ground live: stopped ({stopped_by}): {summary['messages']} messages bridged, {ignored} ignored, "
              f"{summary['clients_seen']} clients subscribed", file=sys.stderr, flush=True)
        if args.json:
            print_json(summary)
        return EXIT_OK

    return with_session(args, Role.LOGGER, serve)


def run_plot(args: argparse.Namespace) -> int:
    """``plot LOG.mcap -o FILE.png``."""
    from ground.plot import NotMcapError, PlotError, plot_log

    log_path = Path(args.log)
    if not log_path.is_file():
        print(f"vfa-ground: LOG: no such file {log_path}", file=sys.stderr)
        return EXIT_USAGE
    try:
        out_path = plot_log(log_path, Path(args.output), title=args.title)
    except NotMcapError as error:   # issue 25, item 13
        print(f"vfa-ground plot: LOG: {error}", file=sys.stderr)
        return EXIT_USAGE
    except PlotError as error:
        print(f"vfa-ground: {error}", file=sys.stderr)
        return EXIT_REJECTED
    print(out_path)
    return EXIT_OK


def run_recover(args: argparse.Namespace) -> int:
    """``recover LOG.mcap [-o OUT.mcap]``: the complete messages of a log whose writer was killed, in a
    finished MCAP (``ground/recover.py``; issue 25, item 19); exit 1 when no message is complete."""
    from ground.recover import NothingToRecover, RecoverError, recover_log

    log_path = Path(args.log)
    if not log_path.is_file():
        what = "not a file" if log_path.exists() else "no such file"
        print(f"vfa-ground recover: LOG: {what} {log_path}", file=sys.stderr)
        return EXIT_USAGE
    try:
        report = recover_log(log_path, None if args.output is None else Path(args.output))
    except NothingToRecover as error:
        print(f"vfa-ground recover: {error}", file=sys.stderr)
        return EXIT_FAILED
    except RecoverError as error:
        print(f"vfa-ground recover: {error}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        print_json(report.to_json())
    else:
        print("\n".join(report.lines()), flush=True)
    return EXIT_OK


# --- parser ------------------------------------------------------------------------------------------

def _add_session_options(parser: argparse.ArgumentParser, top_level: bool = False) -> None:
    """The Zenoh flags, ``--env FILE`` (a session's ground.env) and ``--insecure``: on ``vfa-ground``
    itself (``top_level``) and on each subcommand that opens a session, so that they work before or
    after it (issue 25, item 5); a subcommand's leave what the top level parsed when not given."""
    unset: dict[str, Any] = {} if top_level else {"default": argparse.SUPPRESS}
    parser.add_argument("--env", metavar="FILE", **({"default": None} | unset),
                        help="read a session's VFA_ZENOH_* variables from FILE (vfa-sitl up writes DIR/ground.env)")
    parser.add_argument("--insecure", action="store_true", **unset,
                        help="allow a Zenoh session without credentials (warns; docs/security.md)")
    add_zenoh_arguments(parser, **unset)


SESSION_OPTIONS = ("env", "insecure", "zenoh_mode", "zenoh_connect", "zenoh_listen")   # their argparse dests
#: The longest --timeout: 1e9 s (about 32 years), under threading.TIMEOUT_MAX (about 292 years), past which
#: ``Event.wait`` raises OverflowError; long enough for a follower that never times out in practice (compose's
#: ground service echoes events with --timeout 31536000, a year; tests/test_compose.py checks its options).
MAX_TIMEOUT_S = 1e9


class GroundArgumentParser(argparse.ArgumentParser):
    """``argparse`` with one-line errors and negative numbers as values (issue 25, items 3 and 12).

    A usage error is one line, ``vfa-ground SUBCOMMAND: error: ... (see vfa-ground SUBCOMMAND --help)``,
    and exit 2. An argument that parses as a float (``-1``, ``-1e3``, ``-inf``, ``-nan``) is a value,
    never an option: argparse takes only ``-1`` and ``-1.5`` for negative numbers, so ``step az -inf``
    was "the following arguments are required: VALUE"."""

    def error(self, message: str) -> Any:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def _parse_optional(self, arg_string: str) -> Any:
        if arg_string.startswith("-") and _is_float(arg_string):
            return None   # a positional argument, or the value of the option before it
        return super()._parse_optional(arg_string)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def option_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with the options every subcommand shares (``--timeout``, ``--count``, session
    options given to a subcommand that opens no session), or None; checked before any session."""
    timeout = getattr(args, "timeout", None)
    if timeout is not None and not 0 < timeout <= MAX_TIMEOUT_S:
        return f"--timeout: expected seconds > 0 and at most {MAX_TIMEOUT_S:g}, got {timeout:g}"
    count = getattr(args, "count", None)
    if count is not None and count < 1:
        return f"--count: expected at least 1 sample, got {count}"
    if not getattr(args, "opens_session", True):
        given = [name for name in SESSION_OPTIONS if getattr(args, name, None) not in (None, False)]
        if given:
            flags = ", ".join("--" + name.replace("_", "-") for name in given)
            return f"{flags}: `vfa-ground {args.subcommand}` opens no Zenoh session"
    return None


def _add_query_options(parser: argparse.ArgumentParser, commands: bool = True) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                        help="seconds to wait for the flight software (default: %(default)s)")
    if commands:
        parser.add_argument("--at", type=float, default=None, metavar="SIM_TIME_S",
                            help="apply at this simulation time (default: the next control step)")
    _add_session_options(parser)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vfa-ground`` (also used by tests to check compose commands)."""
    parser = GroundArgumentParser(prog="vfa-ground", description="VFA SITL ground station.")
    _add_session_options(parser, top_level=True)
    subcommands = parser.add_subparsers(dest="subcommand", required=True, metavar="SUBCOMMAND")

    log = subcommands.add_parser("log", help="log vfa/** from Zenoh into MCAP files")
    log.add_argument("--out", required=True, metavar="DIR", help="directory of the log files")
    log.add_argument("--key-expr", default=ALL_KEYS, help="key expression to log (default: %(default)s)")
    log.add_argument("--chunk-size", type=int, default=64 * 1024, metavar="BYTES",
                     help="finish and flush a chunk at this size (default: %(default)s)")
    log.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                     help="finish and flush a chunk at least this often (default: %(default)s s)")
    log.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S wall-clock seconds")
    _add_session_options(log)
    log.set_defaults(handler=run_log)

    live = subcommands.add_parser("live", help="serve vfa/** live to Foxglove (WebSocket; docs/foxglove.md)")
    live.add_argument("--port", type=int, default=DEFAULT_PORT,
                      help="TCP port, 0 for any free one (default: %(default)s)")
    live.add_argument("--host", default=DEFAULT_HOST,
                      help="address to listen on (default: %(default)s; not loopback: needs TLS or --insecure)")
    live.add_argument("--port-file", default=None, metavar="FILE", help="write the port to FILE once listening")
    live.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S wall-clock seconds")
    live.add_argument("--tls-cert", default=None, metavar="PEM", help="serve wss:// with this certificate (PEM)")
    live.add_argument("--tls-key", default=None, metavar="PEM", help="the certificate's PKCS#8 private key (PEM)")
    live.add_argument("--json", action="store_true", help="print a JSON summary at the end")
    _add_session_options(live)
    live.set_defaults(handler=run_live)

    numeric = [c for c in CHANNELS if c.numeric]
    step = subcommands.add_parser("step", help="step a command: " + ", ".join(
        f"{c.name} VALUE ({c.unit})" for c in numeric))
    step.add_argument("channel", metavar="CHANNEL", help=" or ".join(c.name for c in numeric))
    step.add_argument("value", metavar="VALUE", help="; ".join(f"{c.quantity} in {c.unit} ({c.name})" for c in numeric))
    _add_query_options(step)
    step.set_defaults(handler=run_step)

    mode = subcommands.add_parser("mode", help=f"controller mode: {'|'.join(CONTROLLER_MODES)}")
    mode.add_argument("mode", metavar="MODE", help="|".join(CONTROLLER_MODES))
    _add_query_options(mode)
    mode.set_defaults(handler=run_mode)

    adaptation = subcommands.add_parser("adaptation", help=f"adaptation: {'|'.join(ADAPTATION_ACTIONS)}")
    adaptation.add_argument("action", metavar="ACTION", help="|".join(ADAPTATION_ACTIONS))
    _add_query_options(adaptation)
    adaptation.set_defaults(handler=run_adaptation)

    status = subcommands.add_parser("status", help="flight-software status (exit 0 when it answers)")
    _add_query_options(status, commands=False)
    status.set_defaults(handler=run_status)

    echo = subcommands.add_parser("echo", help="print decoded samples of a key expression")
    echo.add_argument("key", metavar="KEY", help="key expression, e.g. vfa/fsw/control")
    echo.add_argument("--count", type=int, default=1, help="samples to wait for (default: %(default)s)")
    echo.add_argument("--json", action="store_true", help="one JSON object per line")
    echo.add_argument("--timeout", type=float, default=5.0, help="seconds (default: %(default)s)")
    _add_session_options(echo)
    echo.set_defaults(handler=run_echo)

    plot = subcommands.add_parser("plot", help="plot a log like the seed's Fig. 1 and Fig. 2")
    plot.add_argument("log", metavar="LOG.mcap")
    plot.add_argument("-o", "--output", required=True, metavar="FILE.png")
    plot.add_argument("--title", default=None)
    plot.set_defaults(handler=run_plot, opens_session=False)

    recover = subcommands.add_parser("recover", help="a finished MCAP from a log whose writer was killed "
                                                     "(every complete message)")
    recover.add_argument("log", metavar="LOG.mcap")
    recover.add_argument("-o", "--output", default=None, metavar="OUT.mcap",
                         help="the recovered file (default: LOG.recovered.mcap beside LOG; never overwritten)")
    recover.add_argument("--json", action="store_true", help="print the report as one JSON object")
    recover.set_defaults(handler=run_recover, opens_session=False)

    play = subcommands.add_parser("play", help="queue a scenario's command sequence (timed by simulation time)")
    play.add_argument("scenario", metavar="SCENARIO.toml")
    _add_query_options(play, commands=False)
    play.set_defaults(handler=run_play)

    pending = subcommands.add_parser("pending", help="list the commands accepted and not yet applied (with units)")
    _add_query_options(pending, commands=False)
    pending.set_defaults(handler=run_pending)

    cancel = subcommands.add_parser("cancel", help="remove pending commands: one by ID, or --all")
    cancel.add_argument("id", nargs="?", default=None, metavar="ID",
                        help="the command id (`vfa-ground pending` lists them; also in a command's answer)")
    cancel.add_argument("--all", action="store_true", help="remove every pending command")
    _add_query_options(cancel, commands=False)
    cancel.set_defaults(handler=run_cancel)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vfa-ground`` console script: the exit code. Whatever the arguments, the
    outcome is that code and, on stderr, one line saying what went wrong (issue 25, item 3)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:   # --help (0), or a usage error, printed as one line (2)
        return stop.code if isinstance(stop.code, int) else EXIT_USAGE
    problem = option_problem(args)
    if problem is not None:
        print(f"vfa-ground {args.subcommand}: error: {problem}", file=sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.handler(args))
    except OSError as error:   # a path: an unwritable --out, a directory given as a file
        print(f"vfa-ground {args.subcommand}: error: {path_error(error)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"vfa-ground {args.subcommand}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as error:   # the last resort: a bug, said to be one, in one line (not hidden)
        text = " ".join(zenoh_error_text(error).split())
        print(f"vfa-ground {args.subcommand}: error: internal error ({type(error).__name__}: {text}); "
              "please report it", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
