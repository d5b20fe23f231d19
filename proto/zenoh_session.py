"""Opening Zenoh sessions the same way in every process, and publishing telemetry on them.

Topology
--------
Default (no environment, no flags): **peer mode over TCP on loopback with explicit endpoints**,
multicast scouting off. Each long-running process listens on a well-known loopback port and
connects to the others', so any two of them meet directly and a missing one costs nothing but
background reconnection attempts:

===========  ======================  ==========================================
role         listens on              connects to
===========  ======================  ==========================================
``fsw``      ``tcp/127.0.0.1:7447``  7448, 7449
``sim``      ``tcp/127.0.0.1:7448``  7447, 7449
``logger``   ``tcp/127.0.0.1:7449``  7447, 7448
``ground``   (nothing)               7447, 7448, 7449 (short-lived CLI commands)
===========  ======================  ==========================================

Compose: **client mode** to a ``zenohd`` router (``VFA_ZENOH_MODE=client``,
``VFA_ZENOH_CONNECT=tcp/zenoh-router:7447``).

Configuration, lowest to highest precedence: the role defaults above, the environment, command
line flags (``add_zenoh_arguments``):

- ``VFA_ZENOH_MODE``: ``peer`` or ``client``;
- ``VFA_ZENOH_CONNECT``: comma-separated endpoints to connect to (empty: none);
- ``VFA_ZENOH_LISTEN``: comma-separated endpoints to listen on (empty: none);
- ``VFA_ZENOH_CONFIG``: path of a Zenoh JSON5 configuration file loaded first (advanced);
- ``VFA_ZENOH_CONNECT_TIMEOUT_MS``: client mode: how long opening waits for the router.

Zenoh API used (eclipse-zenoh 1.x): ``zenoh.Config``, ``Config.insert_json5``, ``zenoh.open``,
``Session.declare_publisher``, ``Encoding.with_schema``, ``CongestionControl.DROP``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from enum import StrEnum

import zenoh
from google.protobuf.message import Message

from proto.topics import PROTOBUF_ENCODING, Topic

ENV_MODE = "VFA_ZENOH_MODE"
ENV_CONNECT = "VFA_ZENOH_CONNECT"
ENV_LISTEN = "VFA_ZENOH_LISTEN"
ENV_CONFIG = "VFA_ZENOH_CONFIG"
ENV_CONNECT_TIMEOUT_MS = "VFA_ZENOH_CONNECT_TIMEOUT_MS"

MODES = ("peer", "client")
DEFAULT_CLIENT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_CONNECT_TIMEOUT_MS = 10_000


class Role(StrEnum):
    """Which process opens the session; selects the default endpoints."""

    FSW = "fsw"
    SIM = "sim"
    LOGGER = "logger"
    GROUND = "ground"


WELL_KNOWN_ENDPOINTS: dict[Role, str] = {
    Role.FSW: "tcp/127.0.0.1:7447",
    Role.SIM: "tcp/127.0.0.1:7448",
    Role.LOGGER: "tcp/127.0.0.1:7449",
}


class ZenohSettingsError(ValueError):
    """A Zenoh setting is invalid; the message names the variable or flag and the value."""


class ZenohSessionError(RuntimeError):
    """Opening a Zenoh session failed; the message says with which settings."""


@dataclass(frozen=True)
class ZenohSettings:
    """How to open a Zenoh session."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None
    connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ZenohSettingsError(f"mode: expected one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("listen", "connect"):
            for endpoint in getattr(self, name):
                _check_endpoint(name, endpoint)
        if self.mode == "client" and not self.connect:
            raise ZenohSettingsError("connect: client mode needs at least one router endpoint, got none")

    def to_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` for these settings."""
        config = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        # Reconnect quickly to a peer or router that restarts (defaults back off to several seconds).
        config.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}),
        )
        if self.mode == "client":
            config.insert_json5("connect/timeout_ms", json.dumps(self.connect_timeout_ms))
        return config

    def describe(self) -> str:
        """One line for logs and error messages."""
        listen = ",".join(self.listen) or "-"
        connect = ",".join(self.connect) or "-"
        return f"zenoh {self.mode} listen={listen} connect={connect}"


def _check_endpoint(name: str, endpoint: str) -> None:
    protocol, separator, address = endpoint.partition("/")
    if not separator or not protocol or ":" not in address:
        raise ZenohSettingsError(f"{name}: endpoint {endpoint!r} is not of the form PROTOCOL/HOST:PORT")


def _split_endpoints(variable: str, text: str) -> tuple[str, ...]:
    endpoints = tuple(part.strip() for part in text.split(",") if part.strip())
    for endpoint in endpoints:
        _check_endpoint(variable, endpoint)
    return endpoints


def default_settings(role: Role | str) -> ZenohSettings:
    """Loopback peer-mode settings of ``role`` (see the module docstring)."""
    role = Role(role)
    own = WELL_KNOWN_ENDPOINTS.get(role)
    others = tuple(endpoint for endpoint in WELL_KNOWN_ENDPOINTS.values() if endpoint != own)
    return ZenohSettings(mode="peer", listen=(own,) if own else (), connect=others)


def settings_from_env(role: Role | str, environ: Mapping[str, str] | None = None) -> ZenohSettings:
    """Role defaults overridden by the ``VFA_ZENOH_*`` environment variables."""
    environ = os.environ if environ is None else environ
    return _override(default_settings(role), environ.get(ENV_MODE), environ.get(ENV_LISTEN),
                     environ.get(ENV_CONNECT), environ.get(ENV_CONFIG), environ.get(ENV_CONNECT_TIMEOUT_MS),
                     names=(ENV_MODE, ENV_LISTEN, ENV_CONNECT, ENV_CONNECT_TIMEOUT_MS))


def _override(
    settings: ZenohSettings,
    mode: str | None,
    listen: str | None,
    connect: str | None,
    config_file: str | None,
    connect_timeout_ms: str | None,
    names: tuple[str, str, str, str],
) -> ZenohSettings:
    mode_name, listen_name, connect_name, timeout_name = names
    changes: dict[str, object] = {}
    if mode is not None and mode.strip():
        mode = mode.strip().lower()
        if mode not in MODES:
            raise ZenohSettingsError(f"{mode_name}: expected one of {', '.join(MODES)}, got {mode!r}")
        if mode != settings.mode:
            changes["mode"] = mode
            if mode == "client":  # a client neither listens nor knows the peers' ports
                changes["listen"] = ()
                changes["connect"] = (DEFAULT_CLIENT_CONNECT,)
    if listen is not None:
        changes["listen"] = _split_endpoints(listen_name, listen)
    if connect is not None:
        changes["connect"] = _split_endpoints(connect_name, connect)
    if config_file:
        changes["config_file"] = config_file
    if connect_timeout_ms is not None and str(connect_timeout_ms).strip():
        try:
            changes["connect_timeout_ms"] = int(connect_timeout_ms)
        except ValueError:
            raise ZenohSettingsError(
                f"{timeout_name}: expected an integer number of milliseconds, got {connect_timeout_ms!r}"
            ) from None
    try:
        return replace(settings, **changes)
    except ZenohSettingsError as error:
        raise ZenohSettingsError(f"{error} (from {mode_name}/{listen_name}/{connect_name})") from None


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-mode``, ``--zenoh-connect`` and ``--zenoh-listen`` (override the environment)."""
    group = parser.add_argument_group("zenoh", "override VFA_ZENOH_MODE / VFA_ZENOH_CONNECT / VFA_ZENOH_LISTEN")
    group.add_argument("--zenoh-mode", choices=MODES, default=None, help="peer (default) or client")
    group.add_argument("--zenoh-connect", default=None, metavar="ENDPOINTS",
                       help="comma-separated endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    group.add_argument("--zenoh-listen", default=None, metavar="ENDPOINTS",
                       help="comma-separated endpoints to listen on ('' for none)")


def settings_from_args(
    args: argparse.Namespace, role: Role | str, environ: Mapping[str, str] | None = None
) -> ZenohSettings:
    """Settings from the role defaults, the environment, then the flags of ``add_zenoh_arguments``."""
    settings = settings_from_env(role, environ)
    return _override(settings, getattr(args, "zenoh_mode", None), getattr(args, "zenoh_listen", None),
                     getattr(args, "zenoh_connect", None), None, None,
                     names=("--zenoh-mode", "--zenoh-listen", "--zenoh-connect", "-"))


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session; ``ZenohSessionError`` names the settings if it fails."""
    try:
        return zenoh.open(settings.to_config())
    except zenoh.ZError as error:
        raise ZenohSessionError(f"cannot open {settings.describe()}: {error}") from None


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and local launchers)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def loopback_endpoint(port: int) -> str:
    """``tcp/127.0.0.1:PORT``."""
    return f"tcp/127.0.0.1:{port}"


def peer_settings(listen_ports: Sequence[int] = (), connect_ports: Sequence[int] = ()) -> ZenohSettings:
    """Loopback peer-mode settings with explicit ports (tests, local launchers)."""
    return ZenohSettings(
        mode="peer",
        listen=tuple(loopback_endpoint(port) for port in listen_ports),
        connect=tuple(loopback_endpoint(port) for port in connect_ports),
    )


def encoding_for(message_type: type[Message]) -> zenoh.Encoding:
    """``application/protobuf;vfa.Truth`` style encoding of a payload type."""
    return zenoh.Encoding(PROTOBUF_ENCODING).with_schema(message_type.DESCRIPTOR.full_name)


def matching_subscribers(publisher: zenoh.Publisher) -> bool:
    """Whether a subscriber currently matches ``publisher`` (handles both 1.x return styles)."""
    status = publisher.matching_status
    return bool(getattr(status, "matching", status))


class TopicPublisher:
    """Publishes one topic's messages, numbering them, never raising into the caller's loop.

    ``publish`` sets ``seq`` (+1 per message from 0) and puts the serialized message with
    congestion control DROP: a slow or absent subscriber makes Zenoh drop samples instead of
    blocking. Failures are counted in ``failed``, not raised, so that telemetry cannot stop a
    control step. Thread-safe.
    """

    def __init__(self, session: zenoh.Session, topic: Topic) -> None:
        self.topic = topic
        self._publisher = session.declare_publisher(
            topic.key, encoding=encoding_for(topic.message_type), congestion_control=zenoh.CongestionControl.DROP
        )
        self._lock = threading.Lock()
        self._next_seq = 0
        self.published = 0
        self.failed = 0

    def publish(self, message: Message) -> int:
        """Number and publish ``message`` (its ``seq`` is overwritten); return the seq used."""
        if not isinstance(message, self.topic.message_type):
            raise TypeError(f"{self.topic.key} carries {self.topic.schema_name}, not {type(message).__name__}")
        with self._lock:
            seq = self._next_seq
            self._next_seq = (self._next_seq + 1) % 2**32
        message.seq = seq
        try:
            self._publisher.put(message.SerializeToString())
            self.published += 1
        except Exception:  # telemetry must never take the caller down
            self.failed += 1
        return seq

    @property
    def has_subscribers(self) -> bool:
        """Whether a subscriber currently matches this topic."""
        return matching_subscribers(self._publisher)

    def close(self) -> None:
        """Undeclare the publisher."""
        self._publisher.undeclare()
