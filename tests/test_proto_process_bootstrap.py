"""The one start-up and exit of ``vfa-sim serve`` and ``vfa-fsw run`` (``proto.process_bootstrap``,
project issue 26, item 8): what it guarantees both processes, checked on the bootstrap itself and,
for the refusal of a bad signing key, through both commands in this process (no process started)."""

from __future__ import annotations

import argparse
import json
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from proto import zenoh_session
from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_PEER_LOST, EXIT_USAGE
from proto.mavlink_link import ENV_SIGNING_KEY, ENV_SIGNING_KEY_FILE, INSECURE_WARNING
from proto.process_bootstrap import ProcessBootstrap, StartRefused, number_argument
from proto.zenoh_session import (
    ENV_PASSWORD,
    ENV_USER,
    UNAUTHENTICATED_WARNING,
    Role,
    ZenohSessionError,
    add_zenoh_arguments,
)

NAME = "vfa-test run"
KEY_HEX = "ab" * 32


def _zenoh_args(*argv: str, insecure: bool = False) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(list(argv))
    args.insecure = insecure
    return args


def _refused_start(bootstrap: ProcessBootstrap, body: Callable[[], object], *errors: type[Exception]) -> int:
    """``bootstrap.run`` of ``body`` read within ``refusing(errors + credential errors)``."""
    def main() -> int:
        with bootstrap.refusing(*errors, *bootstrap.credential_errors):
            body()
        return EXIT_OK

    return bootstrap.run(main)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_asks_the_run_to_stop_and_the_handlers_are_restored(sig: int) -> None:
    before = signal.getsignal(sig)
    stops: list[bool] = []
    with ProcessBootstrap(NAME, Role.FSW).stopping_on_signals(lambda: stops.append(True)):
        os.kill(os.getpid(), sig)   # the handler runs before the next bytecode: no exception, a stop request
        assert stops == [True]
    assert signal.getsignal(sig) is before
    with pytest.raises(RuntimeError), ProcessBootstrap(NAME, Role.FSW).stopping_on_signals(lambda: None):
        raise RuntimeError("the run failed")
    assert signal.getsignal(sig) is before   # restored whichever way the run ended


@pytest.mark.parametrize(("environ", "named"), [
    ({ENV_SIGNING_KEY: "abc"}, f"{ENV_SIGNING_KEY}: expected 64 hexadecimal digits"),
    ({ENV_SIGNING_KEY: "zz" * 32}, f"{ENV_SIGNING_KEY}: not hexadecimal"),
    ({}, f"no MAVLink signing key: set {ENV_SIGNING_KEY}"),
    ({ENV_SIGNING_KEY_FILE: "/no/such/file.key"}, "/no/such/file.key"),
])
def test_a_bad_or_missing_signing_key_refuses_the_start_with_exit_2_naming_it(capsys, environ, named) -> None:
    bootstrap = ProcessBootstrap(NAME, Role.SIM)
    assert _refused_start(bootstrap, lambda: bootstrap.signing_key(insecure=False, environ=environ)) == EXIT_USAGE
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(f"{NAME}: error: ") and named in line, line


def test_insecure_without_a_key_runs_unsigned_and_says_so_in_one_line_each(capsys) -> None:
    bootstrap = ProcessBootstrap(NAME, Role.FSW)
    assert bootstrap.signing_key(insecure=True, environ={}) is None
    assert bootstrap.signing_key(insecure=True, environ={ENV_SIGNING_KEY: KEY_HEX}) == bytes.fromhex(KEY_HEX)
    settings = zenoh_session.settings_from_args(_zenoh_args(insecure=True), Role.FSW, {})
    bootstrap.warn_unsecured(None, settings)
    assert capsys.readouterr().err.splitlines() == [f"{NAME}: {INSECURE_WARNING}", f"{NAME}: {UNAUTHENTICATED_WARNING}"]
    signed = zenoh_session.settings_from_args(_zenoh_args(), Role.FSW, {ENV_USER: "fsw", ENV_PASSWORD: "secret"})
    bootstrap.warn_unsecured(bytes.fromhex(KEY_HEX), signed)
    assert capsys.readouterr().err == ""


def test_zenoh_settings_are_the_roles_and_missing_credentials_refuse_the_start(capsys) -> None:
    bootstrap = ProcessBootstrap(NAME, Role.SIM)
    assert bootstrap.zenoh_settings(_zenoh_args(insecure=True), {}) == zenoh_session.settings_from_args(
        _zenoh_args(insecure=True), Role.SIM, {})
    assert _refused_start(bootstrap, lambda: bootstrap.zenoh_settings(_zenoh_args(), {})) == EXIT_USAGE
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(f"{NAME}: error: {ENV_USER}: no Zenoh credentials") and "--insecure" in line, line


def test_a_session_that_cannot_open_closes_what_was_opened_and_exits_2(capsys, monkeypatch) -> None:
    def no_router(_settings: object) -> None:
        raise ZenohSessionError("cannot open client session: no router")

    monkeypatch.setattr(zenoh_session, "open_session", no_router)
    bootstrap = ProcessBootstrap(NAME, Role.FSW)
    closed: list[str] = []
    settings = zenoh_session.settings_from_args(_zenoh_args(insecure=True), Role.FSW, {})
    code = bootstrap.run(lambda: bootstrap.open_session(settings, lambda: closed.append("endpoint"),
                                                        lambda: closed.append("gcs")))
    assert code == EXIT_USAGE and closed == ["endpoint", "gcs"]
    assert capsys.readouterr().err == f"{NAME}: error: zenoh: cannot open client session: no router\n"


def test_only_the_errors_named_refuse_the_start_others_reach_the_tool_unchanged(capsys) -> None:
    bootstrap = ProcessBootstrap(NAME, Role.SIM)
    assert not issubclass(StartRefused, ValueError)   # the tools' main maps ValueError itself

    def fails(error: Exception) -> Callable[[], int]:
        def main() -> int:
            with bootstrap.refusing(KeyError, prefix="--gains: "):
                raise error
        return main

    assert bootstrap.run(fails(KeyError("field"))) == EXIT_USAGE
    assert capsys.readouterr().err == f"{NAME}: error: --gains: 'field'\n"
    with pytest.raises(ValueError, match="not named"):
        bootstrap.run(fails(ValueError("not named")))
    assert capsys.readouterr().err == ""


@dataclass
class _Outcome:
    never_heard: bool = False
    peer_lost: bool = False


@pytest.mark.parametrize(("outcome", "code", "said"), [
    (_Outcome(), EXIT_OK, False),
    (_Outcome(never_heard=True), EXIT_FAILED, True),
    (_Outcome(peer_lost=True), EXIT_PEER_LOST, True),
])
def test_the_end_writes_the_summary_and_maps_the_outcome_to_its_exit_code(tmp_path: Path, capsys, outcome, code,
                                                                          said) -> None:
    summary = {"end_reason": "the reason", "value": 0.1}
    out = tmp_path / "summary.json"
    assert ProcessBootstrap(NAME, Role.SIM).finish(summary, str(out), outcome) == code
    assert out.read_text() == json.dumps(summary, indent=2) + "\n"
    assert capsys.readouterr().err == (f"{NAME}: the reason\n" if said else "")
    assert ProcessBootstrap(NAME, Role.SIM).finish(summary, None, _Outcome()) == EXIT_OK
    with pytest.raises(ValueError):   # a non-finite value is not written as NaN
        ProcessBootstrap(NAME, Role.SIM).finish({"end_reason": "", "x": float("nan")}, str(out), _Outcome())


@pytest.mark.parametrize(("positive", "text", "message"), [
    (True, "x", "--rate: expected a number, got 'x'"),
    (True, "0", "--rate: expected a finite number > 0, got '0'"),
    (True, "inf", "--rate: expected a finite number > 0, got 'inf'"),
    (False, "nan", "--rate: expected a finite number, got 'nan'"),
])
def test_numeric_flags_are_refused_naming_the_flag(positive: bool, text: str, message: str) -> None:
    parse = number_argument("--rate", positive)
    with pytest.raises(argparse.ArgumentTypeError) as refused:
        parse(text)
    assert str(refused.value) == message
    assert parse("2.5") == 2.5 and number_argument("--az-cmd", positive=False)("-3") == -3.0


def test_both_processes_refuse_a_bad_key_in_the_environment_with_exit_2_naming_it(
        tmp_path: Path, small_gain_table_path: Path, capsys, monkeypatch) -> None:
    """Through ``vfa-sim serve`` and ``vfa-fsw run`` themselves: one line, their own name, before any socket."""
    from fsw.process import add_run_arguments, run_command
    from simulator.serve_cli import add_serve_arguments, cmd_serve

    scenario = tmp_path / "s.toml"
    scenario.write_text('[scenario]\nname = "s"\nduration_s = 1.0\n[trim]\neta_deg = 10.0\n')
    monkeypatch.setenv(ENV_SIGNING_KEY, "abc")
    monkeypatch.delenv(ENV_SIGNING_KEY_FILE, raising=False)
    for tool, add_arguments, command, argv in (
            ("vfa-sim serve", add_serve_arguments, cmd_serve, ["--scenario", str(scenario)]),
            ("vfa-fsw run", add_run_arguments, run_command, ["--gains", str(small_gain_table_path),
                                                             "--link", "udp:127.0.0.1:9"])):
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        assert command(parser.parse_args([*argv, "--insecure"])) == EXIT_USAGE, tool   # a bad key is bad anyway
        [line] = capsys.readouterr().err.splitlines()
        assert line.startswith(f"{tool}: error: {ENV_SIGNING_KEY}: expected 64 hexadecimal digits"), line
