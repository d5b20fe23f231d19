"""`vfa-ground log`: real Zenoh publishers -> logger subprocess -> real MCAP files, read by the mcap tools."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from ground.plot import plot_log, read_log
from proto.generated import vfa_pb2
from proto.topics import CONTROL_KEY, TRUTH_KEY
from proto.zenoh_session import (
    encoding_for,
    free_loopback_port,
    loopback_endpoint,
    matching_subscribers,
    open_session,
    peer_settings,
)

# Every test here starts a process (issue 24: crossing a process boundary makes a test sitl).
pytestmark = pytest.mark.sitl


REPO = Path(__file__).resolve().parents[1]
STEP_US = 10_000


class LoggerProcess:
    """A ``vfa-ground log`` subprocess listening on a loopback port, output in files."""

    def __init__(self, out_dir: Path, port: int, name: str, chunk_size: int = 1024,
                 flush_interval_s: float = 0.2) -> None:
        self.stdout_path = out_dir.parent / f"{name}.stdout"
        self.stderr_path = out_dir.parent / f"{name}.stderr"
        environment = {k: v for k, v in os.environ.items() if not k.startswith("VFA_ZENOH_")}
        with open(self.stdout_path, "w") as stdout, open(self.stderr_path, "w") as stderr:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "ground.cli", "log", "--out", str(out_dir), "--chunk-size", str(chunk_size),
                 "--flush-interval", str(flush_interval_s), "--zenoh-listen", loopback_endpoint(port),
                 "--zenoh-connect=", "--insecure"],  # a bare peer, no router: no credentials
                cwd=REPO, env=environment, stdout=stdout, stderr=stderr)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, then wait; the exit code."""
        self.process.send_signal(signal.SIGTERM)
        return self.process.wait(timeout_s)

    def kill(self) -> None:
        """SIGKILL: no chance to close the file."""
        self.process.kill()
        self.process.wait(10)

    @property
    def stdout(self) -> str:
        return self.stdout_path.read_text()

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()


@pytest.fixture
def publisher_session() -> Iterator[tuple[zenoh.Session, int]]:
    """A peer session that connects to a logger on a fresh port (the logger listens)."""
    port = free_loopback_port()
    session = open_session(peer_settings(connect_ports=[port]))
    yield session, port
    session.close()


def _wait_for_subscriber(publisher: zenoh.Publisher, logger: LoggerProcess, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not matching_subscribers(publisher):
        assert logger.process.poll() is None, f"logger exited: {logger.stderr}"
        assert time.monotonic() < deadline, "logger subscriber never matched"
        time.sleep(0.02)


def _control(seq: int) -> bytes:
    return vfa_pb2.ControlTelemetry(sim_time_us=seq * STEP_US, seq=seq, az=0.1 * seq, az_cmd=1.0, eta=0.17,
                                    eta_cmd=0.17, mode=vfa_pb2.CONTROLLER_MODE_RD2, e_y=[0.1, 0.2, 0.3],
                                    u_cmd=[0.01, -0.02]).SerializeToString()


def _streamed_sequences(path: Path) -> tuple[list[int], str]:
    """Sequences readable from a possibly truncated file with the streaming reader, and how it ended."""
    sequences: list[int] = []
    ending = "complete"
    with open(path, "rb") as stream:
        try:
            for _schema, _channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                sequences.append(message.sequence)
        except Exception as error:  # the cut end of a killed writer's file
            ending = type(error).__name__
    return sequences, ending


def _wait_for_logged(out_dir: Path, count: int, logger: LoggerProcess, timeout_s: float = 20.0,
                     exclude: Path | None = None) -> Path:
    """Wait until the logger's file in ``out_dir`` (other than ``exclude``) holds at least ``count``
    messages in finished chunks (it flushes every 0.2 s here): a condition, not a fixed sleep, so a
    loaded machine makes the test slower, never wrong (issue 24, item 8). The file."""
    deadline = time.monotonic() + timeout_s
    while True:
        assert logger.process.poll() is None, f"logger exited: {logger.stderr}"
        files = [f for f in out_dir.glob("*.mcap") if f != exclude]
        if files and len(_streamed_sequences(files[0])[0]) >= count:
            return files[0]
        assert time.monotonic() < deadline, f"fewer than {count} messages logged within {timeout_s:g} s: {files}"
        time.sleep(0.05)


def test_logger_writes_decodable_indexed_mcap_and_reports_gaps(tmp_path: Path, publisher_session) -> None:
    session, port = publisher_session
    out_dir = tmp_path / "logs"
    logger = LoggerProcess(out_dir, port, "logger")
    control = session.declare_publisher(CONTROL_KEY, encoding=encoding_for(vfa_pb2.ControlTelemetry))
    truth = session.declare_publisher(TRUTH_KEY, encoding=encoding_for(vfa_pb2.Truth))
    _wait_for_subscriber(control, logger)
    _wait_for_subscriber(truth, logger)

    sent_control = [seq for seq in range(30) if seq not in (4, 5)]  # seq 3 -> 6: 2 missing
    before_ns = time.time_ns()
    for seq in sent_control:
        control.put(_control(seq))
        truth.put(vfa_pb2.Truth(sim_time_us=seq * STEP_US, seq=seq,
                                state=vfa_pb2.PlantState(eta=0.17, v=68.0)).SerializeToString())
    session.put("vfa/not/a/topic", b"ignored")
    _wait_for_logged(out_dir, 2 * len(sent_control), logger)       # every control and truth message
    deadline = time.monotonic() + 20.0                              # and the unknown key, reported
    while "ignoring key vfa/not/a/topic" not in logger.stderr:
        assert time.monotonic() < deadline, logger.stderr
        time.sleep(0.05)
    assert logger.stop() == 0, logger.stderr

    assert "sequence gap on vfa/fsw/control: seq 3 -> 6 (2 missing)" in logger.stderr
    summary = json.loads(logger.stdout)
    assert summary["channels"][CONTROL_KEY]["gaps"] == [
        {"after_seq": 3, "next_seq": 6, "missing": 2, "sim_time_us": 6 * STEP_US}]
    assert summary["channels"][TRUTH_KEY]["missing"] == 2
    assert summary["unknown_keys"] == {"vfa/not/a/topic": 1}
    log_path = Path(summary["file"])
    assert json.loads(log_path.with_name(log_path.stem + ".summary.json").read_text()) == summary

    with open(log_path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        mcap_summary = reader.get_summary()
        assert mcap_summary is not None and len(mcap_summary.chunk_indexes) > 1  # chunked, indexed
        assert {channel.topic for channel in mcap_summary.channels.values()} == {CONTROL_KEY, TRUTH_KEY}
        assert {(s.name, s.encoding) for s in mcap_summary.schemas.values()} == {
            ("vfa.ControlTelemetry", "protobuf"), ("vfa.Truth", "protobuf")}
        # log time = the run's wall-clock start (fixed by the first message) + simulation time
        run_start_ns = summary["run_start_unix_ns"]
        assert before_ns - 1_000_000_000 < run_start_ns < time.time_ns()
        clock = {record.name: record.metadata for record in reader.iter_metadata()}["vfa.clock"]
        assert int(clock["run_start_unix_ns"]) == run_start_ns
        decoded_control = []
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            assert message.log_time == run_start_ns + decoded.sim_time_us * 1000
            assert message.publish_time >= message.log_time - 1_000_000_000   # the receive time: no earlier
            assert message.sequence == decoded.seq
            if channel.topic == CONTROL_KEY:
                decoded_control.append(decoded)
    assert [m.seq for m in decoded_control] == sent_control
    # decoded from the schema in the file, not from this repository's generated classes
    assert type(decoded_control[0]) is not vfa_pb2.ControlTelemetry
    assert type(decoded_control[0]).DESCRIPTOR.full_name == "vfa.ControlTelemetry"
    assert list(decoded_control[0].e_y) == pytest.approx([0.1, 0.2, 0.3])

    png = plot_log(log_path, tmp_path / "fig.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_killed_logger_loses_at_most_the_last_chunk_and_a_restart_writes_a_new_file(
        tmp_path: Path, publisher_session) -> None:
    session, port = publisher_session
    out_dir = tmp_path / "logs"
    first = LoggerProcess(out_dir, port, "first", chunk_size=1024, flush_interval_s=0.2)
    control = session.declare_publisher(CONTROL_KEY, encoding=encoding_for(vfa_pb2.ControlTelemetry))
    _wait_for_subscriber(control, first)
    for seq in range(40):
        control.put(_control(seq))
    _wait_for_logged(out_dir, 40, first)  # everything so far is in finished chunks
    for seq in range(40, 45):
        control.put(_control(seq))
    first.kill()
    [killed_file] = out_dir.glob("*.mcap")

    sequences, ending = _streamed_sequences(killed_file)
    assert ending != "complete"  # no footer: the process died before closing the file
    assert sequences[:40] == list(range(40))  # only the last chunk (seq >= 40) may be missing
    assert sequences == list(range(len(sequences)))  # and what is there is intact and in order
    assert read_log(killed_file).truncated

    second = LoggerProcess(out_dir, port, "second", chunk_size=1024, flush_interval_s=0.2)
    time.sleep(0.3)
    _wait_for_subscriber(control, second, timeout_s=15)
    for seq in range(45, 60):
        control.put(_control(seq))
    _wait_for_logged(out_dir, 15, second, exclude=killed_file)
    assert second.stop() == 0, second.stderr
    summary = json.loads(second.stdout)
    new_file = Path(summary["file"])
    assert new_file != killed_file and killed_file.exists()
    assert summary["channels"][CONTROL_KEY]["gaps"] == []  # a fresh logger does not call the resumption a gap
    with open(new_file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert [m.sequence for _s, _c, m in reader.iter_messages()] == list(range(45, 60))


def test_the_file_of_a_killed_logger_is_recovered_into_a_finished_mcap(tmp_path: Path, publisher_session) -> None:
    """Issue 25, item 19: ``vfa-ground recover`` (what is installed; not the ``mcap`` tool's ``recover``)
    makes a finished, indexed MCAP of the file a SIGKILLed logger left, with every complete message."""
    session, port = publisher_session
    out_dir = tmp_path / "logs"
    logger = LoggerProcess(out_dir, port, "killed", chunk_size=1024, flush_interval_s=0.2)
    control = session.declare_publisher(CONTROL_KEY, encoding=encoding_for(vfa_pb2.ControlTelemetry))
    truth = session.declare_publisher(TRUTH_KEY, encoding=encoding_for(vfa_pb2.Truth))
    _wait_for_subscriber(control, logger)
    _wait_for_subscriber(truth, logger)
    for seq in range(50):
        control.put(_control(seq))
        truth.put(vfa_pb2.Truth(sim_time_us=seq * STEP_US, seq=seq).SerializeToString())
    _wait_for_logged(out_dir, 100, logger)
    for seq in range(50, 55):   # perhaps in the chunk the kill loses
        control.put(_control(seq))
    logger.kill()
    [killed_file] = out_dir.glob("*.mcap")
    streamed, ending = _streamed_sequences(killed_file)
    assert ending != "complete" and len(streamed) >= 100

    recovered_path = tmp_path / "recovered.mcap"
    result = subprocess.run([sys.executable, "-m", "ground.cli", "recover", str(killed_file), "-o", str(recovered_path),
                             "--json"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["complete"] is False and report["messages"] == len(streamed)
    assert report["messages_by_topic"][TRUTH_KEY] == 50 and report["messages_by_topic"][CONTROL_KEY] >= 50
    with open(recovered_path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None   # finished: summary, index and footer
        decoded = {CONTROL_KEY: [], TRUTH_KEY: []}
        for _schema, channel, message, message_decoded in reader.iter_decoded_messages(log_time_order=True):
            assert message.sequence == message_decoded.seq
            decoded[channel.topic].append(message_decoded.seq)
        # vfa.clock and vfa.log.summary are written when the logger closes the file: not by a killed one
        assert {record.name for record in reader.iter_metadata()} == {"vfa.log", "vfa.recover"}
    assert decoded[TRUTH_KEY] == list(range(50))
    assert decoded[CONTROL_KEY] == list(range(len(decoded[CONTROL_KEY])))
    assert not read_log(recovered_path).truncated   # vfa-ground plot reads it as a finished log
