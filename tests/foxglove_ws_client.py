"""A small client of the Foxglove WebSocket protocol, for the tests of ``vfa-ground live``
(docs/foxglove.md).

It does what a viewer does, with nothing of this repository: connects with a subprotocol the
server accepts, reads ``serverInfo`` and ``advertise`` (JSON text frames), sends ``subscribe``,
parses the binary ``MessageData`` frames and decodes each payload with the schema the server
advertised (the base64 FileDescriptorSet -> a private ``descriptor_pool`` ->
``message_factory.GetMessageClass``), not with the generated classes of ``proto/``.

Protocol, as checked against the foxglove-sdk 0.30.3 server:

- subprotocols: ``foxglove.sdk.v1`` (advertise carries each channel's schema inline: ``schemaName``,
  ``schemaEncoding``, ``schema``) and ``foxglove.sdk.v1.1`` (advertise carries a ``schemas`` list
  with ids, channels name a ``schemaId``); ``foxglove.websocket.v1`` is refused (HTTP 400);
- binary server frames, little endian: opcode ``0x01`` MessageData = uint32 subscription id,
  uint64 log time (ns), payload; ``0x02`` Time = uint64 timestamp (ns);
- client ``subscribe``: ``{"op": "subscribe", "subscriptions": [{"id": ID, "channelId": N}]}``.
"""

from __future__ import annotations

import base64
import json
import ssl
import struct
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL_V1 = "foxglove.sdk.v1"
SUBPROTOCOL_V1_1 = "foxglove.sdk.v1.1"
SUBPROTOCOLS = (SUBPROTOCOL_V1, SUBPROTOCOL_V1_1)
OPCODE_MESSAGE_DATA = 0x01
OPCODE_TIME = 0x02
_MESSAGE_DATA_HEADER = struct.Struct("<BIQ")   # opcode, subscription id, log time ns
_TIME = struct.Struct("<BQ")


class ProtocolError(RuntimeError):
    """The server sent something the protocol does not allow (or did not send what it must)."""


@dataclass
class AdvertisedChannel:
    """A channel of an ``advertise`` message."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes   # decoded from base64


@dataclass
class MessageData:
    """One binary MessageData frame."""

    subscription_id: int
    channel: AdvertisedChannel
    log_time_ns: int
    payload: bytes
    received_monotonic: float = field(default_factory=time.monotonic)


def parse_message_data(frame: bytes) -> tuple[int, int, bytes]:
    """(subscription id, log time ns, payload) of a MessageData frame (opcode 0x01)."""
    if len(frame) < _MESSAGE_DATA_HEADER.size or frame[0] != OPCODE_MESSAGE_DATA:
        raise ProtocolError(f"not a MessageData frame: {frame[:16].hex()}")
    _opcode, subscription_id, log_time_ns = _MESSAGE_DATA_HEADER.unpack_from(frame)
    return subscription_id, log_time_ns, bytes(frame[_MESSAGE_DATA_HEADER.size:])


class SchemaDecoder:
    """Message classes built from advertised FileDescriptorSets (one private pool)."""

    def __init__(self) -> None:
        self.pool = descriptor_pool.DescriptorPool()
        self._files: set[str] = set()
        self._classes: dict[str, type[Message]] = {}

    def message_class(self, schema_name: str, schema_encoding: str, schema: bytes) -> type[Message]:
        if schema_encoding != "protobuf":
            raise ProtocolError(f"schema {schema_name}: encoding {schema_encoding!r}, this client decodes protobuf")
        cls = self._classes.get(schema_name)
        if cls is None:
            descriptor_set = descriptor_pb2.FileDescriptorSet.FromString(schema)
            for file in descriptor_set.file:   # dependencies first, as MCAP and Foxglove expect
                if file.name not in self._files:
                    self.pool.Add(file)
                    self._files.add(file.name)
            cls = message_factory.GetMessageClass(self.pool.FindMessageTypeByName(schema_name))
            self._classes[schema_name] = cls
        return cls

    def decode(self, channel: AdvertisedChannel, payload: bytes) -> Message:
        return self.message_class(channel.schema_name, channel.schema_encoding, channel.schema).FromString(payload)


class FoxgloveWsClient:
    """A blocking client: ``connect()``, ``wait_for_topics``, ``subscribe``, ``receive``; a context manager."""

    def __init__(self, url: str, subprotocols: tuple[str, ...] = (SUBPROTOCOL_V1,), timeout_s: float = 5.0,
                 ssl_context: ssl.SSLContext | None = None) -> None:
        self.url = url
        self.subprotocols = subprotocols
        self.timeout_s = timeout_s
        self.ssl_context = ssl_context
        self.ws: ClientConnection | None = None
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, AdvertisedChannel] = {}
        self.subscriptions: dict[int, int] = {}   # subscription id -> channel id
        self.time_ns: int | None = None
        self.other_messages: list[dict[str, Any]] = []
        self.decoder = SchemaDecoder()
        self._schemas: dict[int, dict[str, Any]] = {}   # v1.1: schema id -> schema
        self._next_subscription = 1
        self._pending: list[MessageData] = []
        self._stack = ExitStack()

    # -- connection -------------------------------------------------------------------------------
    def connect(self) -> FoxgloveWsClient:
        self._stack = ExitStack()   # websockets >= 17.1: connect() is a context manager
        self.ws = self._stack.enter_context(connect(self.url, subprotocols=list(self.subprotocols),
                                                    open_timeout=self.timeout_s, close_timeout=2.0, max_size=None,
                                                    ssl=self.ssl_context))
        try:
            if self.ws.subprotocol not in self.subprotocols:
                raise ProtocolError(f"the server chose subprotocol {self.ws.subprotocol!r}, asked for "
                                    f"{self.subprotocols}")
            deadline = time.monotonic() + self.timeout_s
            while self.server_info is None:
                self._read_one(deadline)
        except BaseException:
            self.close()
            raise
        return self

    @property
    def subprotocol(self) -> str | None:
        return None if self.ws is None else self.ws.subprotocol

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> FoxgloveWsClient:
        return self.connect()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- reading ----------------------------------------------------------------------------------
    def _read_one(self, deadline: float) -> None:
        assert self.ws is not None, "connect() first"
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"{self.url}: nothing within {self.timeout_s:g} s")
        try:
            frame = self.ws.recv(timeout=remaining)
        except TimeoutError:
            raise TimeoutError(f"{self.url}: no frame within the time left") from None
        except ConnectionClosed as error:
            raise ProtocolError(f"{self.url}: the server closed the connection: {error}") from None
        if isinstance(frame, str):
            self._handle_json(json.loads(frame))
        else:
            self._handle_binary(frame)

    def _handle_json(self, message: dict[str, Any]) -> None:
        op = message.get("op")
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            for schema in message.get("schemas", []):   # foxglove.sdk.v1.1
                self._schemas[int(schema["id"])] = schema
            for channel in message.get("channels", []):
                self.channels[int(channel["id"])] = self._channel(channel)
        elif op == "unadvertise":
            for channel_id in message.get("channelIds", []):
                self.channels.pop(int(channel_id), None)
        else:
            self.other_messages.append(message)

    def _channel(self, channel: dict[str, Any]) -> AdvertisedChannel:
        if "schemaId" in channel:   # v1.1
            schema = self._schemas.get(int(channel["schemaId"]))
            if schema is None:
                raise ProtocolError(f"channel {channel['id']}: unknown schemaId {channel['schemaId']}")
            name, encoding, data = schema["name"], schema["encoding"], schema["data"]
        else:   # v1
            name, encoding, data = channel["schemaName"], channel.get("schemaEncoding", ""), channel["schema"]
        raw = base64.b64decode(data) if encoding in ("protobuf", "flatbuffer") else str(data).encode()
        return AdvertisedChannel(int(channel["id"]), channel["topic"], channel["encoding"], name, encoding, raw)

    def _handle_binary(self, frame: bytes) -> None:
        if not frame:
            raise ProtocolError("empty binary frame")
        if frame[0] == OPCODE_MESSAGE_DATA:
            subscription_id, log_time_ns, payload = parse_message_data(frame)
            channel_id = self.subscriptions.get(subscription_id)
            if channel_id is None:
                raise ProtocolError(f"MessageData for subscription {subscription_id}, which this client never made")
            self._pending.append(MessageData(subscription_id, self.channels[channel_id], log_time_ns, payload))
        elif frame[0] == OPCODE_TIME:
            self.time_ns = _TIME.unpack_from(frame)[1]
        # other opcodes (service call responses, assets, playback state) are not asked for here

    def wait_for_topics(self, topics: list[str] | tuple[str, ...], timeout_s: float | None = None
                        ) -> dict[str, AdvertisedChannel]:
        """The advertised channels of ``topics`` (waits until each is advertised)."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            by_topic = {channel.topic: channel for channel in self.channels.values()}
            if all(topic in by_topic for topic in topics):
                return {topic: by_topic[topic] for topic in topics}
            self._read_one(deadline)

    def subscribe(self, channel: AdvertisedChannel | int) -> int:
        """Subscribe to a channel; the subscription id."""
        assert self.ws is not None, "connect() first"
        channel_id = channel if isinstance(channel, int) else channel.id
        subscription_id = self._next_subscription
        self._next_subscription += 1
        self.subscriptions[subscription_id] = channel_id
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": subscription_id,
                                                                        "channelId": channel_id}]}))
        return subscription_id

    def receive(self, count: int, timeout_s: float) -> list[MessageData]:
        """The next ``count`` MessageData frames; fewer if ``timeout_s`` passes first."""
        deadline = time.monotonic() + timeout_s
        while len(self._pending) < count and time.monotonic() < deadline:
            try:
                self._read_one(deadline)
            except TimeoutError:
                break
        taken, self._pending = self._pending[:count], self._pending[count:]
        return taken

    def decode(self, message: MessageData) -> Message:
        """The payload decoded with the schema its channel advertised."""
        return self.decoder.decode(message.channel, message.payload)
