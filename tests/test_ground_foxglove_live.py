"""`vfa-ground live`: the Zenoh telemetry on a Foxglove WebSocket server (ground/live.py, docs/foxglove.md).

- fast: the flags (security by default), the channels and schemas against the MCAP logger's, the
  run clock, and the data path through a real SDK server on loopback in this process, read by the
  protocol client of ``tests/foxglove_ws_client.py`` (schemas taken from the advertisement);
- ``sitl``: the command as a subprocess on a bare Zenoh peer, then (``slow``) in a real session
  (router, credentials, namespace) with the two SITL processes flying in real time, read by the
  Python client and by the protocol's own JavaScript client (``tests/js``, node + npm).
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import json
import os
import shutil
import signal
import ssl
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import pytest
from mcap.reader import make_reader
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from ground.cli import build_parser, main
from ground.live import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    LiveBridge,
    LiveOptionsError,
    LiveServerOptions,
    is_loopback_host,
    serve_options,
    write_port_file,
)
from ground.logger import McapLogFile
from ground.run_clock import RunClock
from proto.generated import vfa_pb2
from proto.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_data, schema_name
from proto.topics import CONTROL_KEY, TIMING_KEY, TOPICS, TRUTH_KEY
from tests.foxglove_ws_client import (
    SUBPROTOCOL_V1,
    SUBPROTOCOL_V1_1,
    FoxgloveWsClient,
    ProtocolError,
    parse_message_data,
)

REPO = Path(__file__).resolve().parents[1]
JS_DIR = REPO / "tests" / "js"
WAIT_S = 5.0


def _control(step: int, step_us: int = 20_000) -> bytes:
    return vfa_pb2.ControlTelemetry(sim_time_us=step * step_us, seq=step, az=0.1 * step, eta=0.17,
                                    mode=vfa_pb2.CONTROLLER_MODE_RD2, u_cmd=[0.01, -0.02]).SerializeToString()


def _wait_until(condition, timeout_s: float = WAIT_S, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} not reached within {timeout_s:g} s"
        time.sleep(0.01)


# --- flags: security by default ------------------------------------------------------------------------

def test_the_live_subcommand_is_registered_with_loopback_defaults() -> None:
    args = build_parser().parse_args(["live"])
    assert (args.host, args.port, args.port_file, args.duration) == ("127.0.0.1", 8765, None, None)
    assert (args.tls_cert, args.tls_key, args.insecure, args.json) == (None, None, False, False)
    assert args.handler.__name__ == "run_live"
    assert (DEFAULT_HOST, DEFAULT_PORT) == ("127.0.0.1", 8765)
    for flag in ("--env", "--zenoh-mode", "--zenoh-connect", "--zenoh-listen"):   # the usual Zenoh flags
        assert flag in build_parser()._subparsers._group_actions[0].choices["live"].format_help()


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost", "LOCALHOST"])
def test_loopback_hosts_are_served_without_tls(host: str) -> None:
    assert is_loopback_host(host)
    options = serve_options(host, 0)
    assert options.warnings == () and not options.tls and options.url(1234).startswith("ws://")


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", "10.0.0.1", "example.org", "my-laptop"])
def test_a_non_loopback_host_without_tls_is_refused_naming_the_flag(host: str, capsys) -> None:
    assert not is_loopback_host(host)
    with pytest.raises(LiveOptionsError, match="--host"):
        serve_options(host, 8765)
    assert main(["live", "--host", host]) == 2       # refused before anything is opened
    error = capsys.readouterr().err
    assert f"--host {host}" in error and "--tls-cert" in error and "--insecure" in error


def test_insecure_serves_a_non_loopback_host_with_a_warning() -> None:
    options = serve_options("0.0.0.0", 8765, insecure=True)
    assert not options.tls and options.url() == "ws://0.0.0.0:8765"
    [warning] = options.warnings
    assert "--insecure" in warning and "0.0.0.0" in warning and "8765" in warning


def test_tls_serves_a_non_loopback_host_without_a_warning(tmp_path: Path) -> None:
    cert, key = _self_signed(tmp_path)
    options = serve_options("0.0.0.0", 9000, str(cert), str(key))
    assert options.tls and options.warnings == () and options.url() == "wss://0.0.0.0:9000"
    assert options.tls_cert == cert.read_bytes() and options.tls_key == key.read_bytes()
    assert serve_options("::1", 9000, str(cert), str(key)).url() == "wss://[::1]:9000"


@pytest.mark.parametrize(("argv", "named"), [
    (["--port", "65536"], "--port"),
    (["--port", "-1"], "--port"),
    (["--duration", "0"], "--duration"),
    (["--duration", "-2"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--duration", "inf"], "--duration"),
    (["--host", ""], "--host"),
    (["--tls-cert", "cert.pem"], "--tls-cert cert.pem: needs --tls-key"),
    (["--tls-key", "key.pem"], "--tls-key key.pem: needs --tls-cert"),
    (["--tls-cert", "/nonexistent/cert.pem", "--tls-key", "/nonexistent/key.pem"], "--tls-cert /nonexistent/cert.pem"),
    (["--port-file", "/nonexistent/dir/port"], "--port-file /nonexistent/dir/port"),
])
def test_bad_flags_exit_2_naming_the_flag_and_value(argv: list[str], named: str, capsys) -> None:
    assert main(["live", *argv]) == 2
    assert named in capsys.readouterr().err


def test_a_tls_file_that_is_not_pem_is_refused(tmp_path: Path) -> None:
    cert, key = _self_signed(tmp_path)
    (tmp_path / "not.pem").write_text("hello\n")
    with pytest.raises(LiveOptionsError, match=r"--tls-key .*not\.pem: not a PEM file"):
        serve_options("127.0.0.1", 0, str(cert), str(tmp_path / "not.pem"))


def test_the_server_refusing_the_tls_files_or_the_port_names_the_flags(tmp_path: Path) -> None:
    bridge = LiveBridge()
    bad = LiveServerOptions(host="127.0.0.1", port=0, tls_cert=b"-----BEGIN CERTIFICATE-----\nxx\n", tls_key=b"xx")
    with pytest.raises(LiveOptionsError, match="--tls-cert/--tls-key"):
        bridge.start_server(bad)
    server = LiveBridge().start_server(LiveServerOptions(port=0))
    try:
        with pytest.raises(LiveOptionsError, match=f"--host 127.0.0.1 --port {server.port}: cannot listen"):
            bridge.start_server(LiveServerOptions(port=server.port))
    finally:
        server.stop()


def test_the_port_file_is_written_atomically(tmp_path: Path) -> None:
    path = tmp_path / "live.port"
    path.write_text("stale\n")
    write_port_file(path, 40123)
    assert path.read_text() == "40123\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.port"]   # no temporary left behind


# --- channels and schemas: the MCAP logger's ------------------------------------------------------------

def test_every_topic_has_a_channel_with_the_mcap_loggers_encoding_and_schema(tmp_path: Path) -> None:
    bridge = LiveBridge()
    assert sorted(bridge.channels) == sorted(topic.key for topic in TOPICS)
    # What the MCAP logger writes (ground/logger.py), read back from its file.
    log = McapLogFile(tmp_path / "logger.mcap")
    for index, topic in enumerate(TOPICS):
        log.write(topic.key, topic.message_type, topic.message_type(sim_time_us=index).SerializeToString(),
                  index * 1000, index, index)
    log.finish()
    with open(log.path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    logged = {channel.topic: (channel.message_encoding, summary.schemas[channel.schema_id])
              for channel in summary.channels.values()}
    assert sorted(logged) == sorted(bridge.channels)
    for topic in TOPICS:
        channel = bridge.channels[topic.key]
        schema = channel.schema()
        encoding, logged_schema = logged[topic.key]
        assert channel.topic() == topic.key
        assert channel.message_encoding == encoding == MESSAGE_ENCODING == "protobuf"
        assert schema.name == logged_schema.name == schema_name(topic.message_type) == topic.schema_name
        assert schema.encoding == logged_schema.encoding == SCHEMA_ENCODING == "protobuf"
        assert bytes(schema.data) == logged_schema.data == schema_data(topic.message_type)


def test_each_bridge_has_its_own_context() -> None:
    first, second = LiveBridge(), LiveBridge()   # same topics twice: only possible in separate contexts
    assert first.context is not second.context
    assert first.channels[CONTROL_KEY].id() != second.channels[CONTROL_KEY].id()


# --- the data path: run clock, unknown and undecodable samples ------------------------------------------

def test_log_time_is_the_run_clock_anchored_on_the_first_message() -> None:
    bridge = LiveBridge()
    assert isinstance(bridge.clock, RunClock) and bridge.clock.run_start_unix_ns is None
    received = 1_800_000_000_000_000_000
    assert bridge.forward(CONTROL_KEY, _control(50), received) == received   # sim t = 1 s at `received`
    start = received - 1_000_000_000
    assert bridge.clock.run_start_unix_ns == start
    # later messages keep the start whatever their receive time (sim time spacing, not wall clock)
    assert bridge.forward(CONTROL_KEY, _control(51), received + 7_000_000_000) == start + 1_020_000_000
    truth = vfa_pb2.Truth(sim_time_us=500_000, seq=3).SerializeToString()
    assert bridge.forward(TRUTH_KEY, truth, 0) == start + 500_000_000
    shared = RunClock(run_start_unix_ns=42)   # the clock can be given (the same one as a logger's)
    assert LiveBridge(clock=shared).forward(CONTROL_KEY, _control(1), received) == 42 + 20_000_000
    summary = bridge.summary()
    assert summary["run_start_unix_ns"] == start and summary["messages"] == 3
    assert summary["channels"][CONTROL_KEY] == {"schema": "vfa.ControlTelemetry", "messages": 2,
                                                "first_sim_time_us": 1_000_000, "last_sim_time_us": 1_020_000}


def test_unknown_keys_and_undecodable_payloads_are_counted_not_forwarded() -> None:
    bridge = LiveBridge()
    assert bridge.forward("vfa/not/a/topic", b"x", 1) is None
    assert bridge.forward("vfa/not/a/topic", b"y", 2) is None
    assert bridge.forward(TIMING_KEY, b"\xff\xff\xff", 3) is None
    assert bridge.clock.run_start_unix_ns is None    # nothing forwarded, the clock not anchored
    summary = bridge.summary()
    assert summary["unknown_keys"] == {"vfa/not/a/topic": 2} and summary["undecodable"] == {TIMING_KEY: 1}
    assert summary["messages"] == 0


@contextmanager
def _serving(bridge: LiveBridge, options: LiveServerOptions | None = None) -> Iterator[int]:
    server = bridge.start_server(options or LiveServerOptions(port=0))
    try:
        yield server.port
    finally:
        bridge.stop()


@pytest.mark.parametrize("subprotocol", [SUBPROTOCOL_V1, SUBPROTOCOL_V1_1])
def test_a_protocol_client_gets_every_topic_advertised_and_the_payloads_unchanged(subprotocol: str) -> None:
    bridge = LiveBridge()
    with _serving(bridge) as port, FoxgloveWsClient(f"ws://127.0.0.1:{port}", (subprotocol,)) as client:
        assert client.subprotocol == subprotocol
        assert client.server_info["name"] == "vfa-ground live"
        channels = client.wait_for_topics([topic.key for topic in TOPICS])   # before any data flowed
        for topic in TOPICS:
            advertised = channels[topic.key]
            assert (advertised.encoding, advertised.schema_name, advertised.schema_encoding) == (
                "protobuf", topic.schema_name, "protobuf")
            assert advertised.schema == schema_data(topic.message_type)
        client.subscribe(channels[CONTROL_KEY])
        _wait_until(lambda: bridge.listener.snapshot()["subscriptions"] == 1, what="the subscription")
        bridge.forward(CONTROL_KEY, b"\xff\xff", time.time_ns())   # undecodable: not forwarded
        bridge.forward("vfa/other", _control(0), time.time_ns())   # unknown: not forwarded
        payloads = [_control(step) for step in range(1, 31)]
        for payload in payloads:
            bridge.forward(CONTROL_KEY, payload, time.time_ns())
        received = client.receive(len(payloads), WAIT_S)
        assert [message.payload for message in received] == payloads   # unchanged, in order
        start = bridge.clock.run_start_unix_ns
        for step, message in enumerate(received, start=1):
            decoded = client.decode(message)
            assert type(decoded).__module__ != vfa_pb2.__name__   # from the advertised schema
            assert decoded.DESCRIPTOR.full_name == "vfa.ControlTelemetry"
            assert (decoded.sim_time_us, decoded.seq, list(decoded.u_cmd)) == (step * 20_000, step, [0.01, -0.02])
            assert message.log_time_ns == start + decoded.sim_time_us * 1000
        assert bridge.summary()["clients_seen"] == 1
        assert bridge.summary()["subscribed_now"] == [CONTROL_KEY]


def test_the_legacy_subprotocol_is_refused_and_frames_parse() -> None:
    bridge = LiveBridge()
    with _serving(bridge) as port:
        with pytest.raises(InvalidStatus, match="400"):
            with ws_connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"], open_timeout=WAIT_S):
                pass
    frame = bytes([1]) + (7).to_bytes(4, "little") + (123456789).to_bytes(8, "little") + b"\x08\x01"
    assert parse_message_data(frame) == (7, 123456789, b"\x08\x01")
    with pytest.raises(ProtocolError):
        parse_message_data(b"\x02" + bytes(12))


def test_tls_serves_wss_only(tmp_path: Path) -> None:
    cert, key = _self_signed(tmp_path)
    options = serve_options("127.0.0.1", 0, str(cert), str(key))
    bridge = LiveBridge()
    with _serving(bridge, options) as port:
        context = ssl.create_default_context(cadata=cert.read_text())
        with FoxgloveWsClient(f"wss://127.0.0.1:{port}", ssl_context=context) as client:
            assert client.wait_for_topics([CONTROL_KEY])[CONTROL_KEY].schema_name == "vfa.ControlTelemetry"
        with pytest.raises(Exception):   # noqa: B017  (plain ws:// to a TLS server: the handshake fails)
            FoxgloveWsClient(f"ws://127.0.0.1:{port}", timeout_s=2.0).connect()


def _self_signed(directory: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 and its PKCS#8 key (PEM files)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "vfa-ground live test")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(hours=1))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = directory / "cert.pem", directory / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


# --- the command as a process -------------------------------------------------------------------------

class LiveProcess:
    """``vfa-ground live --port 0 --port-file F --json`` as a subprocess, output in files."""

    def __init__(self, workdir: Path, environment: dict[str, str], extra: Sequence[str] = ()) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.port_file = workdir / "live.port"
        self.stdout_path, self.stderr_path = workdir / "live.stdout", workdir / "live.stderr"
        with open(self.stdout_path, "wb") as stdout, open(self.stderr_path, "wb") as stderr:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "ground.cli", "live", "--port", "0", "--port-file", str(self.port_file),
                 "--json", *extra], cwd=REPO, env=environment, stdin=subprocess.DEVNULL, stdout=stdout,
                stderr=stderr)

    def wait_for_port(self, timeout_s: float = 20.0) -> int:
        deadline = time.monotonic() + timeout_s
        while not self.port_file.exists():
            assert self.process.poll() is None, f"vfa-ground live exited {self.process.returncode}: {self.stderr}"
            assert time.monotonic() < deadline, f"no port file within {timeout_s:g} s: {self.stderr}"
            time.sleep(0.02)
        return int(self.port_file.read_text())

    def stop(self, timeout_s: float = 15.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout_s)
            raise

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def summary(self) -> dict:
        return json.loads(self.stdout_path.read_text())


def _without_zenoh_variables() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("VFA_ZENOH_")}


@pytest.mark.sitl
def test_the_command_bridges_a_zenoh_peer_and_summarizes(tmp_path: Path) -> None:
    from proto.zenoh_session import encoding_for, free_loopback_port, loopback_endpoint, open_session, peer_settings

    zenoh_port = free_loopback_port()
    live = LiveProcess(tmp_path, _without_zenoh_variables(),
                       ["--zenoh-listen", loopback_endpoint(zenoh_port), "--zenoh-connect=", "--insecure",
                        "--duration", "30"])
    try:
        port = live.wait_for_port()
        assert f"vfa-ground live: serving ws://127.0.0.1:{port} (Foxglove: open connection, Foxglove WebSocket)" \
            in live.stderr
        with open_session(peer_settings(connect_ports=[zenoh_port])) as session, \
                FoxgloveWsClient(f"ws://127.0.0.1:{port}") as client:
            publisher = session.declare_publisher(CONTROL_KEY, encoding=encoding_for(vfa_pb2.ControlTelemetry))
            client.subscribe(client.wait_for_topics([CONTROL_KEY])[CONTROL_KEY])
            time.sleep(0.5)   # the subscriptions (Zenoh and WebSocket) in place
            session.put("vfa/not/a/topic", b"ignored")
            session.put(TIMING_KEY, b"\xff\xff\xff")
            for step in range(20):
                publisher.put(_control(step))
            received = client.receive(20, WAIT_S)
            assert [client.decode(message).seq for message in received] == list(range(20))
            assert len({m.log_time_ns - client.decode(m).sim_time_us * 1000 for m in received}) == 1
    finally:
        code = live.stop()
    assert code == 0, live.stderr
    summary = live.summary()
    assert summary["channels"][CONTROL_KEY]["messages"] == 20 and summary["messages"] == 20
    assert summary["unknown_keys"] == {"vfa/not/a/topic": 1} and summary["undecodable"] == {TIMING_KEY: 1}
    assert summary["clients_seen"] == 1 and summary["stopped_by"] == "signal"
    assert (summary["url"], summary["port"], summary["tls"]) == (f"ws://127.0.0.1:{port}", port, False)
    assert "unauthenticated" in live.stderr and "--insecure" in live.stderr


@pytest.mark.sitl
def test_duration_ends_the_command_with_a_summary(tmp_path: Path) -> None:
    from proto.zenoh_session import free_loopback_port, loopback_endpoint

    live = LiveProcess(tmp_path, _without_zenoh_variables(),
                       ["--zenoh-listen", loopback_endpoint(free_loopback_port()), "--zenoh-connect=", "--insecure",
                        "--duration", "1"])
    assert live.process.wait(30) == 0, live.stderr
    summary = live.summary()
    assert summary["stopped_by"] == "duration" and 1.0 <= summary["wall_time_s"] < 10
    assert summary["messages"] == 0 and sorted(summary["channels"]) == sorted(topic.key for topic in TOPICS)
    assert "vfa-ground live: stopped (duration)" in live.stderr


# --- a real session: router, credentials, the two processes in real time --------------------------------

LIVE_SCENARIO = textwrap.dedent("""
    [scenario]
    name = "foxglove-live"
    duration_s = 12.0
    controller = "rd2"
    [trim]
    eta_deg = 10.0
    [actuator]
    time_constant_s = 4.0
    [simulation]
    control_rate_hz = 50.0
    internal_step_s = 0.01
""")
STARTUP_TIMEOUT_S = 30.0   # the processes start (kernels loaded from the cache) and the first step is published
MESSAGES = 50
WINDOW_S = 5.0


@contextmanager
def _live_session(tmp_path: Path, gains: Path) -> Iterator[tuple[object, LiveProcess, int]]:
    """A real-time ProcessPair in its own session and ``vfa-ground live`` as the session's logger role."""
    from proto.zenoh_access import AccessRole
    from sitl.bench.processes import ProcessPair

    scenario = tmp_path / "live.toml"
    scenario.write_text(LIVE_SCENARIO)
    pair = ProcessPair(scenario, gains, tmp_path / "run", lockstep=False, fsw_args=["--rate", "50"])
    with pair:
        live = LiveProcess(tmp_path / "live", pair.session.environment(AccessRole.LOGGER), ["--duration", "120"])
        try:
            yield pair, live, live.wait_for_port()
        finally:
            code = live.stop()
        assert code == 0, live.stderr


def _first_message(client: FoxgloveWsClient, pair, live: LiveProcess) -> list:
    """The first MessageData (waits while the processes start; fails at once if one exits)."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        first = client.receive(1, 0.5)
        if first:
            return first
        codes = (pair.sim.poll(), pair.fsw.poll(), live.process.poll())
        assert codes == (None, None, None), (f"exit codes (sim, fsw, live) {codes}\n{pair.stderr('sim')}\n"
                                             f"{pair.stderr('fsw')}\n{live.stderr}")
    raise AssertionError(f"no {CONTROL_KEY} within {STARTUP_TIMEOUT_S:g} s\n{pair.stderr('fsw')}\n{live.stderr}")


@pytest.mark.sitl
@pytest.mark.slow
def test_a_live_session_reaches_a_protocol_client(tmp_path: Path, small_gain_table_path: Path) -> None:
    wall_start_ns = time.time_ns()
    with _live_session(tmp_path, small_gain_table_path) as (pair, live, port):
        assert "user=logger" in live.stderr and pair.session.namespace in live.stderr
        with FoxgloveWsClient(f"ws://127.0.0.1:{port}") as client:
            client.subscribe(client.wait_for_topics([CONTROL_KEY])[CONTROL_KEY])
            pair.start()
            first = _first_message(client, pair, live)
            started = time.monotonic()
            received = first + client.receive(MESSAGES - 1, WINDOW_S)
            elapsed = time.monotonic() - started
        assert len(received) >= MESSAGES, f"{len(received)} messages in {elapsed:.2f} s"
    decoded = [client.decode(message) for message in received]
    sim_times = [message.sim_time_us for message in decoded]
    # Non-decreasing, not increasing: in real time a period whose sample is late is flown at the extrapolated
    # time (fsw/realtime_loop.py: last step + one period), and the late sample, when it comes, at its own
    # time, the same one. Seen on a loaded 2-core host (issue 24, a flake until then); seq is strict.
    assert all(b >= a for a, b in zip(sim_times, sim_times[1:], strict=False)), sim_times
    assert all(b > a for a, b in zip([m.seq for m in decoded], [m.seq for m in decoded][1:], strict=False))
    offsets = {message.log_time_ns - value.sim_time_us * 1000 for message, value in zip(received, decoded, strict=True)}
    assert len(offsets) == 1, offsets   # log_time = run start + sim time, one constant start
    [run_start] = offsets
    assert wall_start_ns - 60e9 < run_start < time.time_ns()
    for value in decoded:
        assert value.mode == vfa_pb2.CONTROLLER_MODE_RD2 and not value.failsafe
        assert abs(value.eta_cmd - 0.17453) < 1e-3 and abs(value.eta - 0.17453) < 0.05
        assert len(value.u_cmd) == 2
    summary = live.summary()
    assert summary["namespace"] == pair.session.namespace
    assert summary["channels"][CONTROL_KEY]["messages"] >= MESSAGES and summary["run_start_unix_ns"] == run_start
    assert summary["unknown_keys"] == {} and summary["undecodable"] == {} and summary["clients_seen"] == 1
    assert summary["channels"][TRUTH_KEY]["messages"] > 0   # the simulator's topics too


# --- the protocol's own client library (node) --------------------------------------------------------------

@pytest.fixture(scope="session")
def js_client_dir() -> Path:
    """tests/js installed (npm ci) in the user's cache, keyed by the content of its files; installed
    into a staging directory and renamed, so that concurrent sessions never see half an install."""
    from proto.cache_dirs import platform_cache_home

    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip(f"the JavaScript client needs node and npm on PATH (node: {node}, npm: {npm})")
    files = ("package.json", "package-lock.json", "foxglove_client.mjs")
    key = hashlib.sha256(b"".join((JS_DIR / name).read_bytes() + b"\0" for name in files)).hexdigest()[:16]
    target = platform_cache_home() / "vfa-sitl" / "foxglove-js" / key
    if (target / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        return target
    staging = target.with_name(f"{key}.staging-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    for name in files:
        shutil.copyfile(JS_DIR / name, staging / name)
    result = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--ignore-scripts"], cwd=staging,
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, f"npm ci failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
    try:
        staging.rename(target)
    except OSError:   # another session installed it first
        shutil.rmtree(staging, ignore_errors=True)
    return target


@pytest.mark.sitl
@pytest.mark.slow
def test_a_live_session_reaches_the_foxglove_ws_protocol_client(js_client_dir: Path, tmp_path: Path,
                                                                small_gain_table_path: Path) -> None:
    client_dir = js_client_dir   # first: skips before the gain table is built if node or npm is missing
    with _live_session(tmp_path, small_gain_table_path) as (pair, live, port):
        node = subprocess.Popen(["node", str(client_dir / "foxglove_client.mjs"), "--url", f"ws://127.0.0.1:{port}",
                                 "--topic", CONTROL_KEY, "--count", str(MESSAGES), "--timeout",
                                 f"{STARTUP_TIMEOUT_S + WINDOW_S:g}"], cwd=client_dir, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(0.5)   # connected and subscribed before the data flows (it would catch up anyway)
            pair.start()
            stdout, stderr = node.communicate(timeout=STARTUP_TIMEOUT_S + WINDOW_S + 10)
        finally:
            if node.poll() is None:
                node.kill()
                node.wait()
    assert node.returncode == 0, f"{stdout}\n{stderr}\n{live.stderr}"
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["ok"] and result["count"] == MESSAGES and result["sim_time_non_decreasing"]   # see above
    assert result["subprotocol"] == SUBPROTOCOL_V1 and result["schema_name"] == "vfa.ControlTelemetry"
    assert result["server_name"] == "vfa-ground live" and result["last_sim_time_us"] > 0
    [offset] = result["log_time_minus_sim_time_ns"]   # log_time = run start + sim time
    assert int(offset) == live.summary()["run_start_unix_ns"]
