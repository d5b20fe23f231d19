"""Self-describing schemas of the protobuf payloads (for MCAP and other tools).

An MCAP channel with protobuf message encoding carries a ``protobuf`` schema whose data is a
serialized ``google.protobuf.FileDescriptorSet`` holding the message's file and every file it
depends on (dependencies first), so that Foxglove, the ``mcap`` CLI or
``mcap_protobuf.decoder.DecoderFactory`` decode the log without this repository's code.
"""

from __future__ import annotations

from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message

SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"


def file_descriptor_set(message_type: type[Message]) -> FileDescriptorSet:
    """The FileDescriptorSet of ``message_type``: its file and all transitive dependencies,
    each file once, dependencies before the files that import them."""
    descriptor_set = FileDescriptorSet()
    added: set[str] = set()

    def add_file(file_descriptor: FileDescriptor) -> None:
        if file_descriptor.name in added:
            return
        added.add(file_descriptor.name)
        for dependency in file_descriptor.dependencies:
            add_file(dependency)
        file_descriptor.CopyToProto(descriptor_set.file.add())

    add_file(message_type.DESCRIPTOR.file)
    return descriptor_set


def schema_data(message_type: type[Message]) -> bytes:
    """Serialized FileDescriptorSet of ``message_type``: the data of an MCAP ``protobuf`` schema."""
    return file_descriptor_set(message_type).SerializeToString(deterministic=True)


def schema_name(message_type: type[Message]) -> str:
    """Full protobuf name of ``message_type`` (``vfa.Truth``): the name of its MCAP schema."""
    return message_type.DESCRIPTOR.full_name
