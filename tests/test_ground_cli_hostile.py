"""`vfa-ground` with hostile arguments, in this process (issue 25, items 3, 5, 11, 12, 13 and 19):
every subcommand turns every bad value into one line on stderr and its exit code, never a
traceback, before any Zenoh session is opened; ``status`` prints units; ``recover`` rewrites the
complete messages of a cut MCAP into a finished one.

Arguments that pass the local checks would open a session: the environment points them at a
router endpoint where nothing listens, in client mode with credentials, so ``open_session`` refuses
at once ("no router at ...", exit 3) and no Zenoh session is ever opened here."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, make_reader

from ground import cli
from ground.logger import McapLogFile
from ground.recover import MCAP_MAGIC, NothingToRecover, recover_log
from ground.status_text import MESSAGE_FIELDS, STATUS_FIELDS, UNKNOWN_UNIT, status_lines
from proto.generated import vfa_pb2
from proto.topics import CONTROL_KEY, TRUTH_KEY
from proto.zenoh_session import (
    ZenohSettings,
    ZenohSettingsError,
    free_loopback_port,
    loopback_endpoint,
    require_authentication,
)
from sitl.run.session import SitlSession

REPO = Path(__file__).resolve().parents[1]
SCENARIO = str(REPO / "scenarios" / "seed-fig1-calibrated.toml")
EXIT_INTERNAL = 1


@pytest.fixture
def closed_router(monkeypatch: pytest.MonkeyPatch) -> str:
    """Client-mode credentials for a router endpoint where nothing listens (no ``VFA_ZENOH_*`` of the caller's)."""
    for name in [name for name in os.environ if name.startswith("VFA_ZENOH_")]:
        monkeypatch.delenv(name)
    endpoint = loopback_endpoint(free_loopback_port())
    monkeypatch.setenv("VFA_ZENOH_MODE", "client")
    monkeypatch.setenv("VFA_ZENOH_CONNECT", endpoint)
    monkeypatch.setenv("VFA_ZENOH_USER", "ground")
    monkeypatch.setenv("VFA_ZENOH_PASSWORD", "not-used")
    return endpoint


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    """Paths the table's ``{name}`` placeholders stand for."""
    text = tmp_path / "notes.txt"
    text.write_text("this is not an MCAP file\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    header_only = tmp_path / "header-only.mcap"
    header_only.write_bytes(_log_bytes(tmp_path / "full.mcap", messages=3)[0][:40])
    complete = tmp_path / "complete.mcap"
    complete.write_bytes(_log_bytes(tmp_path / "full2.mcap", messages=3)[0])
    binary_env = tmp_path / "binary.env"
    binary_env.write_bytes(b"VFA_ZENOH_USER=\xff\xfe\n")
    bad_env = tmp_path / "bad.env"
    bad_env.write_text("PATH=/usr/bin\n")
    closed_env = tmp_path / "closed.env"
    closed_env.write_text(f"VFA_ZENOH_MODE=client\nVFA_ZENOH_CONNECT={loopback_endpoint(free_loopback_port())}\n"
                          "VFA_ZENOH_USER=ground\nVFA_ZENOH_PASSWORD=x\n")
    broken_envs = {}
    for name, line in {"zero_timeout_env": "VFA_ZENOH_CONNECT_TIMEOUT_MS=0",
                       "config_env": f"VFA_ZENOH_CONFIG={tmp_path / 'missing.json5'}",
                       "password_file_env": f"VFA_ZENOH_PASSWORD_FILE={binary_env}"}.items():
        path = tmp_path / f"{name}.env"
        path.write_text(f"VFA_ZENOH_MODE=client\nVFA_ZENOH_USER=ground\n{line}\n"
                        + ("VFA_ZENOH_PASSWORD=x\n" if "PASSWORD_FILE" not in line else ""))
        broken_envs[name] = str(path)
    return {**broken_envs, "dir": str(tmp_path), "text": str(text), "empty": str(empty),
            "header_only": str(header_only), "complete": str(complete), "binary_env": str(binary_env),
            "bad_env": str(bad_env), "closed_env": str(closed_env), "png": str(tmp_path / "out.png"),
            "missing": str(tmp_path / "missing.mcap"), "no_dir": str(tmp_path / "no" / "such" / "dir" / "out.mcap"),
            "scenario": SCENARIO}


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``ground.cli.main(argv)`` in this process: (exit code, stdout, stderr). ``log`` and ``live`` set
    SIGINT/SIGTERM handlers before they open a session: restored here."""
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = cli.main(argv)
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line(code: int, err: str, expected_code: int) -> str:
    assert "Traceback" not in err and ".rs:" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert code == expected_code, err
    return lines[0]


USAGE, REJECTED, NO_ROUTER = 2, 1, 3

# (argv with {placeholders}, exit code, a piece of the one stderr line)
HOSTILE: list[tuple[list[str], int, str]] = [
    # top level
    ([], USAGE, "required: SUBCOMMAND"),
    (["bogus"], USAGE, "invalid choice: 'bogus'"),
    (["--env"], USAGE, "--env: expected one argument"),
    (["--env", "{closed_env}"], USAGE, "required: SUBCOMMAND"),
    (["--zenoh-mode", "router", "status"], USAGE, "--zenoh-mode: invalid choice: 'router'"),
    # log
    (["log"], USAGE, "--out"),
    (["log", "--out", "{dir}", "--chunk-size", "0"], USAGE, "--chunk-size"),
    (["log", "--out", "{dir}", "--chunk-size", "-1"], USAGE, "--chunk-size"),
    (["log", "--out", "{dir}", "--chunk-size", "1e3"], USAGE, "--chunk-size: invalid int value"),
    (["log", "--out", "{dir}", "--flush-interval", "nan"], USAGE, "--flush-interval"),
    (["log", "--out", "{dir}", "--flush-interval", "inf"], USAGE, "--flush-interval"),
    (["log", "--out", "{dir}", "--flush-interval", "-1"], USAGE, "--flush-interval"),
    (["log", "--out", "{dir}", "--duration", "nan"], USAGE, "--duration"),
    (["log", "--out", "{dir}", "--duration", "-inf"], USAGE, "--duration"),
    (["log", "--out", "{dir}", "--duration", "0"], USAGE, "--duration"),
    (["log", "--out", "{dir}", "--key-expr", "bad key##"], USAGE, "--key-expr: 'bad key##' is not a Zenoh key"),
    (["log", "--out", "{dir}", "--key-expr", "vfa/**/**"], USAGE, "--key-expr"),
    (["log", "--out", "{text}"], USAGE, "not a directory"),
    (["log", "--out", "{dir}", "--env", "{binary_env}"], USAGE, "not a UTF-8 text file"),
    (["log", "--out", "{dir}"], NO_ROUTER, "no router at"),
    # live
    (["live", "--port", "-1"], USAGE, "--port"),
    (["live", "--port", "65536"], USAGE, "--port"),
    (["live", "--port", "http"], USAGE, "--port: invalid int value"),
    (["live", "--duration", "nan"], USAGE, "--duration"),
    (["live", "--host", ""], USAGE, "--host"),
    (["live", "--host", "0.0.0.0"], USAGE, "--host 0.0.0.0"),
    (["live", "--tls-cert", "{missing}", "--tls-key", "{missing}"], USAGE, "--tls-cert"),
    (["live", "--port-file", "{no_dir}"], USAGE, "--port-file"),
    (["live", "--port", "0"], NO_ROUTER, "no router at"),
    # step
    (["step"], USAGE, "CHANNEL, VALUE"),
    (["step", "az"], USAGE, "VALUE"),
    (["step", "az", "one"], REJECTED, "value: 'one' is not a number"),
    (["step", "az", "-1", "--at", "1e15"], USAGE, "--at: expected a simulation time"),
    (["step", "az", "-1", "--at", "nan"], USAGE, "--at"),
    (["step", "az", "-1", "--at", "-inf"], USAGE, "--at"),
    (["step", "az", "-1", "--at", "-1"], USAGE, "--at"),
    (["step", "az", "-1", "--at", "soon"], USAGE, "--at: invalid float value"),
    (["step", "az", "1", "--timeout", "nan"], USAGE, "--timeout"),
    (["step", "az", "1", "--timeout", "inf"], USAGE, "--timeout"),
    (["step", "az", "1", "--timeout", "0"], USAGE, "--timeout"),
    (["step", "az", "1", "--timeout", "-1"], USAGE, "--timeout"),
    (["step", "az", "1", "--timeout", "1e300"], USAGE, "--timeout"),
    (["step", "az", "1", "--zenoh-connect", "tcp/127.0.0.1:99999"], USAGE, "--zenoh-connect"),
    (["step", "az", "1", "--zenoh-connect", "nonsense"], USAGE, "--zenoh-connect"),
    (["step", "az", "1", "--env", "{missing}"], USAGE, "--env"),
    (["step", "az", "1", "--env", "{bad_env}"], USAGE, "expected VFA_ZENOH_NAME=VALUE"),
    (["step", "az", "1", "--env", "{zero_timeout_env}"], USAGE, "VFA_ZENOH_CONNECT_TIMEOUT_MS: expected milliseconds"),
    (["step", "az", "1", "--env", "{config_env}"], USAGE, "VFA_ZENOH_CONFIG="),
    (["step", "az", "1", "--env", "{password_file_env}"], USAGE, "VFA_ZENOH_PASSWORD_FILE="),
    (["step", "az", "-inf"], NO_ROUTER, "no router at"),   # a value, for the flight software to refuse
    (["step", "az", "-1e3"], NO_ROUTER, "no router at"),
    (["step", "az", "-1"], NO_ROUTER, "no router at"),
    (["step", "eta", "-nan", "--json"], NO_ROUTER, "no router at"),
    # mode, adaptation
    (["mode"], USAGE, "MODE"),
    (["mode", "rd2", "--at", "1e300"], USAGE, "--at"),
    (["mode", "rd9"], NO_ROUTER, "no router at"),   # the flight software validates the name
    (["adaptation"], USAGE, "ACTION"),
    (["adaptation", "freeze", "--timeout", "-0"], USAGE, "--timeout"),
    # status
    (["status", "extra"], USAGE, "unrecognized arguments: extra"),
    (["status", "--timeout", "nan"], USAGE, "--timeout"),
    (["status", "--env", "{dir}"], USAGE, "--env"),
    (["status"], NO_ROUTER, "no router at"),
    (["--env", "{closed_env}", "status"], NO_ROUTER, "no router at"),
    (["status", "--env", "{closed_env}"], NO_ROUTER, "no router at"),
    # echo
    (["echo", "bad key##"], USAGE, "KEY: 'bad key##' is not a Zenoh key expression"),
    (["echo", ""], USAGE, "KEY"),
    (["echo", "/vfa"], USAGE, "KEY"),
    (["echo", "vfa/**", "--count", "0"], USAGE, "--count"),
    (["echo", "vfa/**", "--count", "-1"], USAGE, "--count"),
    (["echo", "vfa/**", "--count", "many"], USAGE, "--count: invalid int value"),
    (["echo", "vfa/**", "--timeout", "inf"], USAGE, "--timeout"),
    (["echo", "vfa/**"], NO_ROUTER, "no router at"),
    # plot
    (["plot"], USAGE, "LOG.mcap"),
    (["plot", "{missing}", "-o", "{png}"], USAGE, "no such file"),
    (["plot", "{text}", "-o", "{png}"], USAGE, "not an MCAP file"),
    (["plot", "{empty}", "-o", "{png}"], USAGE, "not an MCAP file (it is empty)"),
    (["plot", "{dir}", "-o", "{png}"], USAGE, "no such file"),
    (["--insecure", "plot", "{complete}", "-o", "{png}"], USAGE, "opens no Zenoh session"),
    # recover
    (["recover"], USAGE, "LOG.mcap"),
    (["recover", "{missing}"], USAGE, "no such file"),
    (["recover", "{dir}"], USAGE, "not a file"),
    (["recover", "{text}"], USAGE, "not an MCAP file"),
    (["recover", "{header_only}"], REJECTED, "nothing to recover"),
    (["recover", "{complete}", "-o", "{complete}"], USAGE, "that is the input"),
    (["recover", "{complete}", "-o", "{text}"], USAGE, "the file exists"),
    (["recover", "{complete}", "-o", "{no_dir}"], USAGE, "no such directory"),
    (["--env", "{closed_env}", "recover", "{complete}"], USAGE, "opens no Zenoh session"),
    # play
    (["play"], USAGE, "SCENARIO.toml"),
    (["play", "{missing}"], USAGE, "does not exist"),
    (["play", "{text}"], USAGE, "not valid TOML"),
    (["play", "{dir}"], USAGE, "Is a directory"),
    (["play", "{scenario}", "--timeout", "nan"], USAGE, "--timeout"),
    (["play", "{scenario}"], NO_ROUTER, "no router at"),
]

def subcommands() -> set[str]:
    """The subcommands ``vfa-ground`` has now."""
    parser = cli.build_parser()
    return set(next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction)).choices)


if "pending" in subcommands():   # issue 25, item 4's subcommands, added at the same time
    HOSTILE += [
        (["pending", "extra"], USAGE, "unrecognized arguments: extra"),
        (["pending", "--timeout", "nan"], USAGE, "--timeout"),
        (["pending"], NO_ROUTER, "no router at"),
        (["cancel"], USAGE, "exactly one of"),
        (["cancel", "-1"], USAGE, "ID"),
        (["cancel", "abc"], USAGE, "ID"),
        (["cancel", "99999999999"], USAGE, "ID"),
        (["cancel", "1", "--all"], USAGE, "exactly one of"),
        (["cancel", "1", "--timeout", "-inf"], USAGE, "--timeout"),
        (["cancel", "1"], NO_ROUTER, "no router at"),
    ]


@pytest.mark.parametrize(("argv", "expected_code", "piece"), HOSTILE,
                         ids=[" ".join(argv) or "(nothing)" for argv, _, _ in HOSTILE])
def test_every_bad_argument_is_one_line_and_its_exit_code(argv: list[str], expected_code: int, piece: str,
                                                         files: dict[str, str], closed_router: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_main([argument.format(**files) for argument in argv], capsys)
    line = assert_one_line(code, err, expected_code)
    assert piece in line, line
    if "--json" in argv:   # the no-answer document
        assert json.loads(out)["answered"] is False


def test_every_subcommand_is_in_the_hostile_table() -> None:
    tried = {argument for argv, _, _ in HOSTILE for argument in argv}
    assert subcommands() <= tried, subcommands() - tried


NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                    st.sampled_from(["-inf", "inf", "-nan", "nan", "-1e3", "1e15", "-0", "1_000", "0x10", "", " "]),
                    st.text(alphabet="-+.0123456789eEinfa _#", max_size=8))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=NUMBERS, at=NUMBERS, timeout=NUMBERS)
def test_step_with_any_numbers_ends_in_one_line(value: str, at: str, timeout: str, closed_router: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    code, _out, err = run_main(["step", "az", value, "--at", at, "--timeout", timeout], capsys)
    assert code in (USAGE, REJECTED, NO_ROUTER), err
    assert_one_line(code, err, code)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.text(max_size=12))
def test_echo_with_any_key_ends_in_one_line(key: str, closed_router: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, _out, err = run_main(["echo", key, "--timeout", "0.1"], capsys)
    assert code in (USAGE, NO_ROUTER), err
    assert_one_line(code, err, code)


def test_an_unexpected_exception_is_one_line_naming_it_an_internal_error(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def broken(_args: object) -> int:
        raise KeyError("a bug\nover two lines")

    monkeypatch.setattr(cli, "run_status", broken)
    code, _out, err = run_main(["status"], capsys)
    line = assert_one_line(code, err, EXIT_INTERNAL)
    assert line.startswith("vfa-ground status: error: internal error (KeyError: ") and "please report it" in line


# --- issue 25, item 5: session options before or after the subcommand ---------------------------------

@pytest.mark.parametrize("subcommand", [["status"], ["step", "az", "-1"], ["echo", "vfa/**"], ["log", "--out", "d"],
                                        ["live"], ["play", "s.toml"], ["mode", "rd2"]])
def test_session_options_work_before_and_after_the_subcommand(subcommand: list[str]) -> None:
    options = ["--env", "g.env", "--insecure", "--zenoh-connect", "tcp/127.0.0.1:1"]
    for argv in ([*options, *subcommand], [*subcommand, *options]):
        args = cli.build_parser().parse_args(argv)
        assert (args.env, args.insecure, args.zenoh_connect) == ("g.env", True, "tcp/127.0.0.1:1"), argv
    args = cli.build_parser().parse_args(["--env", "top.env", *subcommand, "--env", "sub.env"])
    assert args.env == "sub.env"   # the one nearer the subcommand's own options wins
    assert cli.build_parser().parse_args(subcommand).env is None


def _suggested_commands(text: str) -> list[list[str]]:
    return [match.split()[1:] for match in re.findall(r"`(vfa-ground [^`]*)`", text)]


def test_the_forms_the_messages_and_the_ground_env_header_suggest_parse(tmp_path: Path) -> None:
    with pytest.raises(ZenohSettingsError) as refused:
        require_authentication(ZenohSettings(), insecure=False)
    header = SitlSession(tmp_path).write_ground_env(tmp_path / "ground.env").read_text().splitlines()[0]
    suggested = _suggested_commands(str(refused.value)) + _suggested_commands(header)
    assert len(suggested) >= 3, (str(refused.value), header)
    for argv in suggested:
        args = cli.build_parser().parse_args([part.replace("DIR", str(tmp_path)) for part in argv])
        assert args.env is not None and args.subcommand == "status", argv


# --- issue 25, item 11: status with units ----------------------------------------------------------

def test_every_status_field_has_a_unit_format() -> None:
    assert [field.name for field in vfa_pb2.Status.DESCRIPTOR.fields if field.name not in STATUS_FIELDS] == []
    for full_name, formats in MESSAGE_FIELDS.items():
        descriptor = next(f.message_type for f in vfa_pb2.Status.DESCRIPTOR.fields
                          if f.message_type is not None and f.message_type.full_name == full_name)
        assert [field.name for field in descriptor.fields if field.name not in formats] == []


def test_status_text_shows_eta_in_degrees_and_no_bare_number() -> None:
    status = vfa_pb2.Status(sim_time_us=4_550_000, seq=7, process="vfa-fsw", mode=vfa_pb2.CONTROLLER_MODE_RD2,
                            eta_cmd=math.radians(10.0), az_cmd=-1.5, clock=vfa_pb2.CLOCK_MODE_REALTIME, rate_hz=100.0,
                            commands_accepted=3, uptime_s=12.25,
                            realtime=vfa_pb2.RealtimeSetup(requested=True, scheduler_policy="SCHED_FIFO",
                                                           scheduler_priority=80, cpu_affinity=[0, 1], spin_us=200.0))
    lines = status_lines(status)
    assert lines[0] == "vfa-fsw answered: mode rd2, sim t=4.550000 s"
    assert "  eta_cmd: 10 deg" in lines and "  az_cmd: -1.5 ft/s^2" in lines and "  rate: 100 Hz" in lines
    assert "  sim_time: 4.550000 s" in lines and "  commands_accepted: 3 commands" in lines
    assert "  uptime: 12.250 s (wall clock)" in lines and "    spin: 200 us" in lines
    text = "\n".join(lines)
    assert "0.1745" not in text and UNKNOWN_UNIT not in text
    for line in lines[1:]:
        value = line.partition(": ")[2]
        assert not re.fullmatch(r"[-+]?[0-9.]+(e[-+]?[0-9]+)?", value), f"a number without its unit: {line!r}"


def test_status_text_says_unset_for_an_absent_message_field() -> None:
    assert "  realtime: (unset)" in status_lines(vfa_pb2.Status())


# --- issue 25, items 13 and 19: not MCAP, and recovering a cut log ------------------------------------

def _log_bytes(path: Path, messages: int = 60) -> tuple[bytes, int]:
    """A log written by the project's logger file (``McapLogFile``, small chunks): its bytes and the size of
    its data section before the summary (what a killed logger leaves at best)."""
    log = McapLogFile(path, chunk_size=400, flush_interval_s=3600.0)
    log.add_metadata("vfa.clock", {"run_start_unix_ns": "0"})
    for seq in range(messages):
        control = vfa_pb2.ControlTelemetry(sim_time_us=seq * 10_000, seq=seq, az=0.01 * seq)
        log.write(CONTROL_KEY, vfa_pb2.ControlTelemetry, control.SerializeToString(), seq * 10_000_000,
                  seq * 10_000_000, seq)
        if seq % 4 == 0:
            truth = vfa_pb2.Truth(sim_time_us=seq * 10_000, seq=seq // 4)
            log.write(TRUTH_KEY, vfa_pb2.Truth, truth.SerializeToString(), seq * 10_000_000, seq * 10_000_000,
                      seq // 4)
    log.flush()
    data_section = path.stat().st_size
    log.finish()
    return path.read_bytes(), data_section


def _streamed(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, sequence, payload) of every message the standard streaming reader yields before the cut."""
    found = []
    with open(path, "rb") as stream:
        try:
            for _schema, channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                found.append((channel.topic, message.sequence, message.data))
        except Exception:  # the cut end of a killed writer's file
            pass
    return found


def test_recover_rewrites_every_complete_message_of_a_cut_log(tmp_path: Path) -> None:
    full, data_section = _log_bytes(tmp_path / "full.mcap")
    cuts = sorted({len(full), data_section, data_section - 1, data_section - 40, len(full) // 3, 3000})
    for cut in cuts:
        source = tmp_path / f"cut-{cut}.mcap"
        source.write_bytes(full[:cut])
        expected = _streamed(source)
        assert expected, cut
        report = recover_log(source)
        with open(report.output, "rb") as stream:   # a finished file: the standard indexed reader reads it
            reader = make_reader(stream)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count == len(expected)
            recovered = [(channel.topic, message.sequence, message.data)
                         for _schema, channel, message in reader.iter_messages(log_time_order=False)]
            metadata = {record.name: record.metadata for record in reader.iter_metadata()}
            assert set(metadata) == {"vfa.clock", "vfa.recover"}
            assert metadata["vfa.recover"]["read_bytes"] == str(report.read_bytes)
        assert recovered == expected, cut
        assert report.message_count == len(expected) and report.read_bytes <= cut
        assert report.complete == (cut == len(full)) and bool(report.stop_reason) == (cut != len(full))
    assert len(_streamed(tmp_path / f"cut-{data_section}.mcap")) == 60 + 15   # a chunk boundary keeps everything


def test_recover_from_the_command_line_reports_per_topic_and_where_it_stopped(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    full, data_section = _log_bytes(tmp_path / "full.mcap")
    source = tmp_path / "killed.mcap"
    source.write_bytes(full[:data_section - 5])
    code, out, err = run_main(["recover", str(source), "-o", str(tmp_path / "fixed.mcap"), "--json"], capsys)
    assert code == 0 and err == "", err
    report = json.loads(out)
    assert report["messages"] == sum(report["messages_by_topic"].values()) > 0
    assert set(report["messages_by_topic"]) == {CONTROL_KEY, TRUTH_KEY}
    assert report["complete"] is False and report["file_bytes"] == data_section - 5
    assert report["read_bytes"] < report["file_bytes"] and "ends inside a record" in report["stop_reason"]
    code, out, err = run_main(["recover", str(source)], capsys)
    assert code == 0 and err == ""
    assert out.startswith(f"recovered {report['messages']} messages into {tmp_path / 'killed.recovered.mcap'}: ")
    assert f"stopped at byte {report['read_bytes']} of {report['file_bytes']} bytes" in out


def test_recover_writes_nothing_when_nothing_is_complete(tmp_path: Path) -> None:
    full, _ = _log_bytes(tmp_path / "full.mcap")
    source = tmp_path / "cut.mcap"
    source.write_bytes(full[:len(MCAP_MAGIC) + 30])
    with pytest.raises(NothingToRecover):
        recover_log(source)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["cut.mcap", "full.mcap"]


def test_plot_of_a_file_that_is_not_mcap_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = tmp_path / "log.mcap"
    text.write_text("ID,time,az\n1,0.0,0.1\n")
    code, _out, err = run_main(["plot", str(text), "-o", str(tmp_path / "x.png")], capsys)
    line = assert_one_line(code, err, USAGE)
    assert line == (f"vfa-ground plot: LOG: {text}: not an MCAP file (it does not start with the MCAP magic "
                    "bytes \\x89MCAP0\\r\\n)")


@pytest.fixture(autouse=True)
def _no_zenoh_session_is_opened(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The fast lane's promise: none of these tests opens a Zenoh session."""
    import zenoh

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("a test of tests/test_ground_cli_hostile.py opened a Zenoh session")

    monkeypatch.setattr(zenoh, "open", refuse)
    yield


class _Reply:
    """A Zenoh reply stub: ``ok`` None and an error payload (what a router sends when a query times out)."""

    def __init__(self, error: bytes) -> None:
        self.ok = None
        self.err = type("Err", (), {"payload": type("Payload", (), {"to_bytes": lambda _self: error})()})()


class _TimingOutSession:
    def __init__(self, error: bytes) -> None:
        self.error, self.queries = error, 0

    def get(self, key: str, payload: bytes, encoding: object, timeout: float) -> list[_Reply]:
        self.queries += 1
        return [_Reply(self.error)]


def test_a_timeout_reply_from_the_router_is_no_answer_and_other_error_replies_are_bad_answers() -> None:
    """The router answers a query nobody may receive (the ACL) with the error reply "Timeout" once its
    timeout passed: that is no answer (exit 3, "no answer on ..."), not a bad answer (seen in CI: the
    logger role's status query)."""
    from ground.command_client import NoAnswerError, QueryReplyError, query_status

    with pytest.raises(NoAnswerError, match="no answer on vfa/fsw/status"):
        query_status(_TimingOutSession(b"Timeout"), timeout_s=0.05)
    with pytest.raises(QueryReplyError, match="error reply: refused"):
        query_status(_TimingOutSession(b"refused"), timeout_s=0.05)
