"""Ground logger: every ``vfa/**`` sample from Zenoh into an MCAP file.

The file is self-describing, as Foxglove and the ``mcap`` tools expect:

- one channel per key expression (topic = the key, e.g. ``vfa/fsw/control``), message encoding
  ``protobuf``, schema = the payload type's FileDescriptorSet (``proto.schemas``);
- log time = the run's wall-clock start + simulation time, in ns since the Unix epoch
  (``ground.run_clock.RunClock``: the start is fixed by the first message received), so a viewer
  shows the date and logs of several runs line up; the simulation time stays in every message
  (``sim_time_us``) and the start in the metadata (``vfa.clock``) and the summary; publish time =
  the logger's wall-clock receive time (ns since the Unix epoch); message sequence = ``seq``;
- chunked (zstd) and indexed; the chunk in progress is written and flushed to the OS whenever
  it reaches ``chunk_size`` bytes or is ``flush_interval_s`` old, so a logger killed at any
  moment loses at most that last chunk (read such a file with a streaming reader, or repair
  it with ``vfa-ground recover LOG.mcap``: ``ground/recover.py``).

Sequence numbers are tracked per key: a jump is a gap (printed at once on stderr and listed in
the summary), a repeat is a duplicate, a drop to a lower number is a publisher restart. The
first message of a key after the logger starts is never a gap, so a logger restarted mid-run
starts a new file cleanly. On SIGINT/SIGTERM (or after ``duration_s``) the logger drains what
it received, closes the file with its index and writes ``<file stem>.summary.json`` beside it.

Payloads on keys that ``proto.topics`` does not define, or that do not parse as their key's
type, are not written; they are counted in the summary.
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

import zenoh
from google.protobuf.message import DecodeError, Message
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ground.run_clock import RunClock
from proto.lockstep import MAX_POLL_S
from proto.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_data, schema_name
from proto.topics import ALL_KEYS, topic_for_key

DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_INTERVAL_S = 1.0
LOG_FILE_PREFIX = "vfa"
SUMMARY_SUFFIX = ".summary.json"
UNDECLARE_TIMEOUT_S = 2.0


@dataclass
class SequenceGap:
    """Messages missing on one key: seq jumped from ``after_seq`` to ``next_seq``."""

    after_seq: int
    next_seq: int
    missing: int
    sim_time_us: int


@dataclass
class ChannelRecord:
    """What the logger saw on one key expression."""

    key: str
    schema: str
    messages: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    first_sim_time_us: int | None = None
    last_sim_time_us: int | None = None
    missing: int = 0
    duplicates: int = 0
    publisher_restarts: int = 0
    gaps: list[SequenceGap] = field(default_factory=list)

    def observe(self, seq: int, sim_time_us: int) -> SequenceGap | None:
        """Account for one message; the gap it reveals, if any."""
        gap = None
        if self.last_seq is None:
            self.first_seq = seq
            self.first_sim_time_us = sim_time_us
        elif seq == self.last_seq:
            self.duplicates += 1
        elif seq < self.last_seq:
            self.publisher_restarts += 1
        elif seq > self.last_seq + 1:
            gap = SequenceGap(self.last_seq, seq, seq - self.last_seq - 1, sim_time_us)
            self.gaps.append(gap)
            self.missing += gap.missing
        self.messages += 1
        self.last_seq = seq
        self.last_sim_time_us = sim_time_us
        return gap


class McapLogFile:
    """An MCAP file of protobuf payloads, one channel per key, flushed chunk by chunk."""

    def __init__(self, path: Path, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S) -> None:
        self.path = path
        self._chunk_size = chunk_size
        self._flush_interval_s = flush_interval_s
        self._stream = open(path, "wb")  # closed in finish()
        # The writer's own chunk limit is set out of reach: this class finalizes chunks (flush)
        # itself, so that each finished chunk also reaches the OS at once.
        self._writer = McapWriter(self._stream, chunk_size=2**62, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="vfa-ground log")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._unflushed_bytes = 0
        self._last_flush = time.monotonic()
        self.messages = 0
        self._finished = False

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """Write a metadata record (name -> string map)."""
        self._writer.add_metadata(name, values)

    def _channel_id(self, key: str, message_type: type[Message]) -> int:
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            name = schema_name(message_type)
            schema_id = self._schema_ids.get(name)
            if schema_id is None:
                schema_id = self._writer.register_schema(name=name, encoding=SCHEMA_ENCODING,
                                                         data=schema_data(message_type))
                self._schema_ids[name] = schema_id
            channel_id = self._writer.register_channel(topic=key, message_encoding=MESSAGE_ENCODING,
                                                       schema_id=schema_id)
            self._channel_ids[key] = channel_id
        return channel_id

    def write(self, key: str, message_type: type[Message], payload: bytes, log_time_ns: int,
              publish_time_ns: int, sequence: int) -> None:
        """Append one serialized message on channel ``key``."""
        channel_id = self._channel_id(key, message_type)
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=payload,
                                 publish_time=publish_time_ns, sequence=sequence % 2**32)
        self.messages += 1
        self._unflushed_bytes += len(payload) + 31  # message record overhead
        if self._unflushed_bytes >= self._chunk_size:
            self.flush()

    def flush_if_due(self) -> None:
        """Flush the chunk in progress if it is older than the flush interval."""
        if self._unflushed_bytes and time.monotonic() - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything written so far to the OS."""
        self._writer.flush()
        self._unflushed_bytes = 0
        self._last_flush = time.monotonic()

    def finish(self) -> None:
        """Write the summary section (index, statistics) and close the file."""
        if self._finished:
            return
        self._finished = True
        self._writer.finish()
        self._stream.close()


def new_log_path(out_dir: Path, now: datetime | None = None) -> Path:
    """A file name in ``out_dir`` that does not exist yet: ``vfa-YYYYmmddTHHMMSSZ-PID[-N].mcap``."""
    now = now or datetime.now(UTC)
    stem = f"{LOG_FILE_PREFIX}-{now:%Y%m%dT%H%M%S}Z-{os.getpid()}"
    candidate = out_dir / f"{stem}.mcap"
    index = 1
    while candidate.exists():
        candidate = out_dir / f"{stem}-{index}.mcap"
        index += 1
    return candidate


def summary_path_for(log_path: Path) -> Path:
    """``<stem>.summary.json`` beside the log."""
    return log_path.with_name(log_path.stem + SUMMARY_SUFFIX)


@dataclass
class _ReceivedSample:
    key: str
    payload: bytes
    receive_time_ns: int


class ZenohMcapLogger:
    """Subscribes to ``key_expr`` on a Zenoh session and writes every sample to a new MCAP file.

    The Zenoh callback only copies the payload into a queue; the thread that calls ``run``
    decodes, tracks sequence numbers and writes.
    """

    def __init__(self, session: zenoh.Session, out_dir: Path, key_expr: str = ALL_KEYS,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 report: TextIO = sys.stderr, namespace: str | None = None, zenoh_session: str = "") -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.key_expr = key_expr
        self.namespace = namespace
        self.log_file = McapLogFile(new_log_path(out_dir), chunk_size, flush_interval_s)
        self.channels: dict[str, ChannelRecord] = {}
        self.unknown_keys: dict[str, int] = {}
        self.undecodable: dict[str, int] = {}
        self._report = report
        self._received: queue.SimpleQueue[_ReceivedSample] = queue.SimpleQueue()
        self._closing = False
        self._started_utc = datetime.now(UTC).isoformat(timespec="seconds")
        self._started = time.monotonic()
        self.clock = RunClock()
        self.log_file.add_metadata("vfa.log", {
            "key_expr": key_expr,
            "log_time": RunClock().describe()["log_time"],
            "sim_time": "sim_time_us in every message; the run's start is in the vfa.clock record",
            "publish_time": "logger receive wall-clock time in ns since the Unix epoch",
            "sequence": "seq from the payload",
            "started_utc": self._started_utc,
            # the session's Zenoh key namespace (keys on the wire are NAMESPACE/vfa/...; topics here are vfa/...)
            "namespace": namespace or "",
            # how the logger's own Zenoh session was opened (mode, router, user or "unauthenticated"):
            # ZenohSettings.describe(), never the password
            "zenoh_session": zenoh_session,
        })
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    @property
    def path(self) -> Path:
        """The MCAP file being written."""
        return self.log_file.path

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT or self._closing:
            return
        self._received.put(_ReceivedSample(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def _say(self, text: str) -> None:
        print(f"vfa-ground log: {text}", file=self._report, flush=True)

    def _process(self, sample: _ReceivedSample) -> None:
        topic = topic_for_key(sample.key)
        if topic is None:
            if sample.key not in self.unknown_keys:
                self._say(f"ignoring key {sample.key}: not a key expression of proto/topics.py")
            self.unknown_keys[sample.key] = self.unknown_keys.get(sample.key, 0) + 1
            return
        try:
            message = topic.message_type.FromString(sample.payload)
        except DecodeError:
            if sample.key not in self.undecodable:
                self._say(f"dropping undecodable payload on {sample.key} (expected {topic.schema_name})")
            self.undecodable[sample.key] = self.undecodable.get(sample.key, 0) + 1
            return
        sim_time_us = int(message.sim_time_us)  # type: ignore[attr-defined]  # field 1 of every topic
        seq = int(message.seq)  # type: ignore[attr-defined]  # field 2 of every topic
        record = self.channels.get(sample.key)
        if record is None:
            record = self.channels[sample.key] = ChannelRecord(sample.key, topic.schema_name)
        gap = record.observe(seq, sim_time_us)
        if gap is not None:
            self._say(f"sequence gap on {sample.key}: seq {gap.after_seq} -> {gap.next_seq} "
                      f"({gap.missing} missing) at sim t={sim_time_us / 1e6:.6f} s")
        self.log_file.write(sample.key, topic.message_type, sample.payload,
                            self.clock.log_time_ns(sim_time_us, sample.receive_time_ns), sample.receive_time_ns, seq)

    def run(self, stop: threading.Event, duration_s: float | None = None) -> dict[str, Any]:
        """Log until ``stop`` is set (or ``duration_s`` passes); close the file; return the summary."""
        stopped_by = "stop"
        try:
            while not stop.is_set():
                if duration_s is not None and time.monotonic() - self._started >= duration_s:
                    stopped_by = "duration"
                    break
                try:
                    sample = self._received.get(timeout=MAX_POLL_S)
                except queue.Empty:
                    self.log_file.flush_if_due()
                    continue
                self._process(sample)
                self.log_file.flush_if_due()
        finally:
            # The file is closed before Zenoh is touched: undeclaring a subscriber can block in
            # zenoh-python (issue 10: 1 logger in 7 hung on SIGINT), and the log must be whole anyway.
            self._closing = True
            while True:  # what arrived before the stop
                try:
                    self._process(self._received.get_nowait())
                except queue.Empty:
                    break
            summary = self.summary(stopped_by)
            self.log_file.add_metadata("vfa.clock", self.clock.describe())
            self.log_file.add_metadata("vfa.log.summary", {"json": json.dumps(summary, sort_keys=True)})
            self.log_file.finish()
            summary_path_for(self.path).write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n",
                                                   encoding="utf-8")
            undeclare = threading.Thread(target=self._subscriber.undeclare, daemon=True)
            undeclare.start()
            undeclare.join(UNDECLARE_TIMEOUT_S)
        return summary

    def summary(self, stopped_by: str = "") -> dict[str, Any]:
        """Counts, sequence gaps per key, ignored keys: what ``<stem>.summary.json`` holds."""
        return {
            "file": str(self.path),
            "key_expr": self.key_expr,
            "namespace": self.namespace,
            "started_utc": self._started_utc,
            "run_start_unix_ns": self.clock.run_start_unix_ns,
            "wall_time_s": round(time.monotonic() - self._started, 3),
            "stopped_by": stopped_by,
            "messages": self.log_file.messages,
            "gaps": sum(len(record.gaps) for record in self.channels.values()),
            "missing": sum(record.missing for record in self.channels.values()),
            "channels": {key: asdict(record) for key, record in sorted(self.channels.items())},
            "unknown_keys": dict(sorted(self.unknown_keys.items())),
            "undecodable": dict(sorted(self.undecodable.items())),
        }
