"""One start-up and exit for the two SITL processes, ``vfa-sim serve`` and ``vfa-fsw run`` (project
issue 26, item 8; process contract docs/sitl-processes.md, exit codes ``proto.exit_codes``).

What the two ``main`` functions (``simulator.serve_cli.cmd_serve``, ``fsw.process.run_command``)
do alike, each step a call of :class:`ProcessBootstrap` so that each process keeps its own order of
checks and its own resources:

- the numeric flags: :func:`number_argument` (argparse type, ``FLAG: expected ...``);
- bad input refuses the start: :meth:`ProcessBootstrap.refusing` turns the errors named into
  :class:`StartRefused`, which :meth:`ProcessBootstrap.run` prints as ``NAME: error: TEXT`` and
  ends with ``EXIT_USAGE`` (2);
- the credentials: the MAVLink signing key (``VFA_MAVLINK_KEY`` / ``VFA_MAVLINK_KEY_FILE``, required
  unless ``--insecure``) and the role's Zenoh settings (:meth:`~ProcessBootstrap.signing_key`,
  :meth:`~ProcessBootstrap.zenoh_settings`, their errors :attr:`~ProcessBootstrap.credential_errors`),
  then one warning line each for what ``--insecure`` leaves unsecured (:meth:`~ProcessBootstrap.warn_unsecured`);
- the Zenoh session (:meth:`~ProcessBootstrap.open_session`: refused as ``zenoh: ...``, what was
  opened before it closed);
- SIGTERM and SIGINT end the run cleanly: :meth:`~ProcessBootstrap.stopping_on_signals` asks the
  process to stop and restores the previous handlers afterwards;
- the end: ``--summary-json`` written, then exit 1 (``EXIT_FAILED``) if the peer was never heard,
  4 (``EXIT_PEER_LOST``) if it fell silent, else 0, the first two with the end reason on stderr
  (:meth:`~ProcessBootstrap.finish`).

What stays with each process: its flags and their checks, its link endpoint, its own resources
(telemetry, ground station), the real-time setup and garbage collection (``proto.realtime``, applied
inside the process's real-time loop) and the record it writes. Other exceptions are not caught here:
they reach the tool's ``main`` (``simulator.cli``, ``fsw.cli``), which maps them as before.

Imports stay light (argparse types are needed when the CLI builds its parser): MAVLink loads when a
key is read.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

from proto import zenoh_session
from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_PEER_LOST, EXIT_USAGE
from proto.zenoh_session import UNAUTHENTICATED_WARNING, Role, ZenohSessionError, ZenohSettings, ZenohSettingsError

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def number_argument(flag: str, positive: bool = True) -> Callable[[str], float]:
    """The argparse type of a numeric flag: a finite number (``> 0`` if ``positive``), else the
    usage error ``FLAG: expected ..., got 'TEXT'`` (exit 2)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected a number, got {text!r}") from None
        if not math.isfinite(value) or (positive and value <= 0):
            raise argparse.ArgumentTypeError(f"{flag}: expected a finite number{' > 0' if positive else ''}, "
                                             f"got {text!r}")
        return value

    return parse


class StartRefused(Exception):
    """The process refuses to start (bad input): :meth:`ProcessBootstrap.run` prints
    ``NAME: error: TEXT`` and returns ``EXIT_USAGE``. Not a ``ValueError``: the tools' ``main``
    never sees it."""


class RunOutcome(Protocol):
    """How a process's run ended, for its exit code."""

    @property
    def never_heard(self) -> bool: ...   # the peer was never heard within --connect-timeout (exit 1)

    @property
    def peer_lost(self) -> bool: ...     # the peer, once heard, fell silent for --peer-timeout (exit 4)


class ProcessBootstrap:
    """The start-up and exit of the SITL process ``name`` (``"vfa-sim serve"``, ``"vfa-fsw run"``)
    in the Zenoh ``role`` (project issue 26, item 8; module docstring)."""

    def __init__(self, name: str, role: Role) -> None:
        self.name = name
        self.role = role

    # -- start-up ----------------------------------------------------------------------------
    def run(self, main: Callable[[], int]) -> int:
        """``main()``'s exit code; a :class:`StartRefused` from it: its message on stderr, ``EXIT_USAGE``."""
        try:
            return main()
        except StartRefused as refusal:
            print(f"{self.name}: error: {refusal}", file=sys.stderr)
            return EXIT_USAGE

    @contextmanager
    def refusing(self, *errors: type[Exception], prefix: str = "") -> Iterator[None]:
        """Within: an exception of ``errors`` refuses the start (:class:`StartRefused` with
        ``prefix`` and its message)."""
        try:
            yield
        except errors as error:
            raise StartRefused(f"{prefix}{error}") from None

    def refuse(self, text: str, *close_first: Callable[[], None]) -> StartRefused:
        """The refusal ``text`` to raise, once what ``close_first`` closes is closed (in that order)."""
        for close in close_first:
            close()
        return StartRefused(text)

    @property
    def credential_errors(self) -> tuple[type[Exception], ...]:
        """What :meth:`signing_key` and :meth:`zenoh_settings` raise on bad input (for :meth:`refusing`)."""
        from proto.mavlink_link import SigningKeyError

        return SigningKeyError, ZenohSettingsError

    def signing_key(self, insecure: bool, environ: Mapping[str, str] | None = None) -> bytes | None:
        """The MAVLink signing key from the environment; None only with ``--insecure`` and no key
        (``proto.mavlink_link.signing_key_for_run``; ``SigningKeyError`` names the variable)."""
        from proto.mavlink_link import signing_key_for_run

        return signing_key_for_run(insecure, environ)

    def zenoh_settings(self, args: argparse.Namespace, environ: Mapping[str, str] | None = None) -> ZenohSettings:
        """The role's Zenoh settings: defaults, environment, flags (``ZenohSettingsError`` names what is wrong)."""
        return zenoh_session.settings_from_args(args, self.role, environ)

    def warn_unsecured(self, signing_key: bytes | None, settings: ZenohSettings) -> None:
        """One stderr line each for an unsigned link and an unauthenticated session (``--insecure``)."""
        from proto.mavlink_link import INSECURE_WARNING

        if signing_key is None:   # --insecure without a key
            print(f"{self.name}: {INSECURE_WARNING}", file=sys.stderr)
        if not settings.authenticated:   # --insecure without Zenoh credentials
            print(f"{self.name}: {UNAUTHENTICATED_WARNING}", file=sys.stderr)

    def open_session(self, settings: ZenohSettings, *close_on_failure: Callable[[], None]) -> Any:
        """The Zenoh session (``proto.zenoh_session.open_session``); if it cannot be opened, what
        ``close_on_failure`` closes is closed and the start refused: ``zenoh: WHY``."""
        try:
            return zenoh_session.open_session(settings)
        except ZenohSessionError as error:
            raise self.refuse(f"zenoh: {error}", *close_on_failure) from None

    # -- the run -----------------------------------------------------------------------------
    @contextmanager
    def stopping_on_signals(self, request_stop: Callable[[], None]) -> Iterator[None]:
        """Within: SIGTERM and SIGINT call ``request_stop()`` (the run ends at its next wait, cleanly);
        the previous handlers are restored on the way out."""
        previous = {sig: signal.signal(sig, lambda *_: request_stop()) for sig in STOP_SIGNALS}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def finish(self, summary: Mapping[str, Any], summary_json: str | None, outcome: RunOutcome) -> int:
        """The end of the run: ``summary`` to ``summary_json`` (if given), then the exit code of
        ``outcome`` (1 never heard, 4 peer lost, with ``summary["end_reason"]`` on stderr; else 0)."""
        if summary_json:
            Path(summary_json).write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        if outcome.never_heard:
            print(f"{self.name}: {summary['end_reason']}", file=sys.stderr)
            return EXIT_FAILED
        if outcome.peer_lost:
            print(f"{self.name}: {summary['end_reason']}", file=sys.stderr)
            return EXIT_PEER_LOST
        return EXIT_OK
