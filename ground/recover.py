"""`vfa-ground recover`: a finished MCAP from one whose writer was killed (issue 25, item 19).

A logger killed at any moment (``vfa-ground log``, docs/sitl-contracts.md section 4) leaves a file
without its summary section and footer, perhaps ending inside a record. :func:`recover_log` reads
such a file from the start with the ``mcap`` package's streaming reader
(``mcap.stream_reader.StreamReader``, chunk CRCs checked), stops at the first record that is cut
or does not check, and writes every complete message, with its schema and channel, and the
metadata and attachment records before that point, into a new MCAP finished by
``mcap.writer.Writer`` (chunked, zstd, indexed): the standard reader, Foxglove and
``vfa-ground plot`` read it like any finished log. A metadata record ``vfa.recover`` says what it
was recovered from and where that stopped (the logger writes ``vfa.clock`` and ``vfa.log.summary``
when it closes its file: a killed logger's file has neither; the run's start is still
``log_time - sim_time_us * 1000`` of any message). The input is never modified; the output is
written beside its final name and renamed into place, so a failed recovery leaves nothing.

The report says how many messages were recovered per topic and where the input stopped (the end
of its last complete record, the file's size and why reading ended). Nothing but the installed
``mcap`` package is needed (the ``mcap`` command-line tool's ``recover`` is not installed here).
"""

from __future__ import annotations

import os
import struct
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

MCAP_MAGIC = b"\x89MCAP0\r\n"   # the 8 bytes every MCAP file starts (and a finished one ends) with
RECOVERED_SUFFIX = ".recovered.mcap"
RECOVER_METADATA = "vfa.recover"   # the metadata record saying what the file was recovered from


class RecoverError(ValueError):
    """The input cannot be recovered from (not an MCAP file, unreadable) or the output cannot be
    written where asked; the message names the file."""


class NothingToRecover(RecoverError):
    """The input is an MCAP file but holds no complete message."""


def mcap_magic_problem(path: Path) -> str | None:
    """None when ``path`` starts with the MCAP magic bytes, else what it is instead (issue 25, item 13:
    a file that is not MCAP is named so, not read as an empty log)."""
    with open(path, "rb") as stream:
        start = stream.read(len(MCAP_MAGIC))
    if start == MCAP_MAGIC:
        return None
    if not start:
        return f"{path}: not an MCAP file (it is empty)"
    if MCAP_MAGIC.startswith(start):
        return f"{path}: not an MCAP file (only {len(start)} bytes, fewer than the 8 of the MCAP magic)"
    return f"{path}: not an MCAP file (it does not start with the MCAP magic bytes \\x89MCAP0\\r\\n)"


def default_output_path(source: Path) -> Path:
    """``LOG.recovered.mcap`` beside ``LOG.mcap``."""
    return source.with_name(source.stem + RECOVERED_SUFFIX)


@dataclass
class RecoveryReport:
    """What :func:`recover_log` read and wrote."""

    source: Path
    output: Path
    file_bytes: int
    complete: bool = False        # the input has its footer: its writer finished it
    read_bytes: int = 0           # the end of the input's last complete record (all of it when complete)
    stop_reason: str = ""         # why reading ended before the footer ("" when complete)
    messages: Counter[str] = field(default_factory=Counter)   # topic -> messages recovered
    metadata: int = 0             # metadata records copied
    attachments: int = 0          # attachment records copied
    orphans: int = 0              # messages on a channel (or channel on a schema) never defined: not copied

    @property
    def message_count(self) -> int:
        return sum(self.messages.values())

    def to_json(self) -> dict[str, Any]:
        """The report as a JSON-ready dict (sizes in bytes, counts in messages or records)."""
        return {"source": str(self.source), "output": str(self.output), "complete": self.complete,
                "file_bytes": self.file_bytes, "read_bytes": self.read_bytes, "stop_reason": self.stop_reason,
                "messages": self.message_count, "messages_by_topic": dict(sorted(self.messages.items())),
                "metadata_records": self.metadata, "attachment_records": self.attachments,
                "orphan_messages": self.orphans}

    def lines(self) -> list[str]:
        """The report for a person: what was written, then where the input stopped (with units)."""
        topics = ", ".join(f"{topic} {count} messages" for topic, count in sorted(self.messages.items()))
        written = (f"recovered {self.message_count} messages into {self.output}: {topics}; "
                   f"{self.metadata} metadata records, {self.attachments} attachments")
        if self.orphans:
            written += f"; {self.orphans} messages without their channel or schema not copied"
        if self.complete:
            return [written, f"{self.source} was complete ({self.file_bytes} bytes, with its footer): the output "
                             "is a rewritten copy"]
        return [written, f"{self.source} stopped at byte {self.read_bytes} of {self.file_bytes} bytes: "
                         f"{self.stop_reason}"]


def _stop_reason(error: BaseException, read_bytes: int, file_bytes: int) -> str:
    """Why the streaming reader stopped at ``read_bytes``, in words."""
    if isinstance(error, EndOfFile) and read_bytes == file_bytes:
        return "the file ends after a complete record, without a summary or footer (its writer did not finish it)"
    # a record longer than what is left of the file (the limit is the file's size) is cut too
    if isinstance(error, EndOfFile | struct.error | RecordLengthLimitExceeded):
        return (f"the file ends inside a record ({file_bytes - read_bytes} bytes of an incomplete record "
                "not recovered; its writer was stopped before it finished the file)")
    if isinstance(error, CRCValidationError):
        return f"the next chunk is corrupt ({error}); nothing after it was read"
    return f"the next record is unreadable ({type(error).__name__}: {error}); nothing after it was read"


class _Copier:
    """Copies records into ``writer``, mapping the input's schema and channel ids to the output's."""

    def __init__(self, writer: Writer, report: RecoveryReport) -> None:
        self.writer = writer
        self.report = report
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.schema_ids: dict[int, int] = {}    # input schema id -> output schema id
        self.channel_ids: dict[int, int] = {}   # input channel id -> output channel id

    def _output_channel(self, channel_id: int) -> int | None:
        known = self.channel_ids.get(channel_id)
        if known is not None:
            return known
        channel = self.channels.get(channel_id)
        if channel is None:
            return None
        schema_id = 0
        if channel.schema_id != 0:
            if channel.schema_id not in self.schema_ids:
                schema = self.schemas.get(channel.schema_id)
                if schema is None:
                    return None
                self.schema_ids[channel.schema_id] = self.writer.register_schema(schema.name, schema.encoding,
                                                                                 schema.data)
            schema_id = self.schema_ids[channel.schema_id]
        output_id = self.writer.register_channel(channel.topic, channel.message_encoding, schema_id,
                                                 dict(channel.metadata))
        self.channel_ids[channel_id] = output_id
        return output_id

    def copy(self, record: Any) -> None:
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            channel_id = self._output_channel(record.channel_id)
            if channel_id is None:
                self.report.orphans += 1
                return
            self.writer.add_message(channel_id, record.log_time, record.data, record.publish_time, record.sequence)
            self.report.messages[self.channels[record.channel_id].topic] += 1
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, dict(record.metadata))
            self.report.metadata += 1
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                       record.data)
            self.report.attachments += 1


def recover_log(source: Path, output: Path | None = None) -> RecoveryReport:
    """Rewrite the complete messages of the MCAP ``source`` (truncated or not) into the finished MCAP
    ``output`` (default ``LOG.recovered.mcap``); the report. :class:`RecoverError` (nothing written)
    when ``source`` is not an MCAP file, ``output`` exists or is ``source``, or no message is complete."""
    output = default_output_path(source) if output is None else output
    problem = mcap_magic_problem(source)
    if problem is not None:
        raise RecoverError(problem)
    if output.exists():
        same = output.resolve() == source.resolve()
        raise RecoverError(f"-o {output}: " + ("that is the input; give another path" if same else
                                               "the file exists; remove it or give another path"))
    if not output.parent.is_dir():
        raise RecoverError(f"-o {output}: no such directory {output.parent}")
    file_bytes = source.stat().st_size
    report = RecoveryReport(source=source, output=output, file_bytes=file_bytes)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{output.name}.", suffix=".tmp", dir=output.parent)
    try:
        with open(source, "rb") as stream, os.fdopen(descriptor, "wb") as out_stream:
            writer = Writer(out_stream, compression=CompressionType.ZSTD)
            header_seen = False
            copier = _Copier(writer, report)
            # A record cannot be longer than the file: a cut length field must not make the reader
            # allocate gigabytes.
            records = StreamReader(stream, validate_crcs=True, record_size_limit=file_bytes).records
            while True:
                try:
                    record = next(records)
                except StopIteration:   # the footer and the closing magic were read
                    report.complete = True
                    report.read_bytes = file_bytes
                    break
                except Exception as error:  # the cut end of a killed writer's file surfaces in many forms
                    report.stop_reason = _stop_reason(error, report.read_bytes, file_bytes)
                    break
                if isinstance(record, Header) and not header_seen:
                    header_seen = True
                    writer.start(profile=record.profile, library=f"vfa-ground recover ({record.library})")
                elif isinstance(record, Footer):
                    pass
                elif header_seen:
                    copier.copy(record)
                report.read_bytes = stream.tell()
            if not header_seen:
                raise NothingToRecover(f"{source}: nothing to recover: the MCAP header record is incomplete "
                                       f"({file_bytes} bytes)")
            if report.message_count == 0:
                raise NothingToRecover(f"{source}: nothing to recover: no complete message in its {file_bytes} bytes; "
                                       f"{report.stop_reason or 'the file has no message'}")
            writer.add_metadata(RECOVER_METADATA, {
                "source": str(source), "source_bytes": str(file_bytes), "read_bytes": str(report.read_bytes),
                "complete": str(report.complete).lower(), "stop_reason": report.stop_reason})
            writer.finish()
        os.replace(temporary, output)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return report
