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

Launcher sessions (``vfa-sitl run`` / ``up``, ``sitl.run.session``) and compose: **client mode** to a
router of the session (``VFA_ZENOH_MODE=client``, ``VFA_ZENOH_CONNECT=tcp/...``) with a per-role
user and password and the router's access-control list (``proto.zenoh_access``), in the session's
key namespace (``VFA_ZENOH_NAMESPACE``, e.g. ``sitl/s1a2b3c4d``: Zenoh prefixes every key on the
wire, so the processes and the MCAP keep the ``vfa/...`` keys of ``proto.topics``).

Authentication is on by default: opening a session without a user (``VFA_ZENOH_USER``) is refused
with ``ZenohSettingsError`` unless the tool was given ``--insecure`` (which warns).

Configuration, lowest to highest precedence: the role defaults above, the environment, command
line flags (``add_zenoh_arguments``):

- ``VFA_ZENOH_MODE``: ``peer`` or ``client``;
- ``VFA_ZENOH_CONNECT``: comma-separated endpoints to connect to (empty: none);
- ``VFA_ZENOH_LISTEN``: comma-separated endpoints to listen on (empty: none);
- ``VFA_ZENOH_CONFIG``: path of a Zenoh JSON5 configuration file loaded first (advanced);
- ``VFA_ZENOH_CONNECT_TIMEOUT_MS``: client mode: how long opening waits for the router;
- ``VFA_ZENOH_USER`` and ``VFA_ZENOH_PASSWORD`` or ``VFA_ZENOH_PASSWORD_FILE``: Zenoh
  user/password authentication (``transport/auth/usrpwd``); the file form is for Docker secrets;
- ``VFA_ZENOH_NAMESPACE``: the session's key namespace (Zenoh's ``namespace``).

Scouting is off (multicast and gossip): a process meets only the endpoints it is given.

Failures say what is wrong (issue 25, item 8): ``open_session`` in client mode first tries a plain
TCP connection to each ``tcp/`` router endpoint, so that nothing listening fails at once with
``no router at tcp/HOST:PORT`` instead of after the connect timeout; when a router listens but the
session is not opened within the timeout, a session with a user says ``authentication refused for
user X at ADDRESS (wrong user or password?)``. Zenoh's own error texts are kept without the Rust
source paths they end with (``zenoh_error_text``). Key expressions given on a command line are
checked with Zenoh's parser before a session is opened (``check_key_expr``).

Zenoh API used (eclipse-zenoh 1.x): ``zenoh.Config``, ``Config.insert_json5``, ``zenoh.open``,
``Session.declare_publisher``, ``Encoding.with_schema``, ``CongestionControl.DROP``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path

import zenoh
from google.protobuf.message import Message

from proto.topics import PROTOBUF_ENCODING, Topic

ENV_MODE = "VFA_ZENOH_MODE"
ENV_CONNECT = "VFA_ZENOH_CONNECT"
ENV_LISTEN = "VFA_ZENOH_LISTEN"
ENV_CONFIG = "VFA_ZENOH_CONFIG"
ENV_CONNECT_TIMEOUT_MS = "VFA_ZENOH_CONNECT_TIMEOUT_MS"
ENV_USER = "VFA_ZENOH_USER"
ENV_PASSWORD = "VFA_ZENOH_PASSWORD"
ENV_PASSWORD_FILE = "VFA_ZENOH_PASSWORD_FILE"
ENV_NAMESPACE = "VFA_ZENOH_NAMESPACE"

MODES = ("peer", "client")
DEFAULT_CLIENT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_CONNECT_TIMEOUT_MS = 10_000
MAX_CONNECT_TIMEOUT_MS = 2**31 - 1   # Zenoh's connect/timeout_ms (issue 25, item 3: 0 or -5 were passed on)
PROBE_TIMEOUT_S = 1.0   # the plain TCP connection that tells "no router there" from "refused" (issue 25, item 8)
_RUST_SOURCE_PATH = re.compile(r"\s+at /\S+\.rs:\d+\.?")   # zenoh's errors end with "at /root/.cargo/...rs:388."
_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_NAMESPACE = re.compile(r"[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*")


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
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    namespace: str | None = None

    def __post_init__(self) -> None:
        if (self.user is None) != (self.password is None):
            raise ZenohSettingsError(f"{ENV_USER}/{ENV_PASSWORD}: a user needs a password and a password a user")
        if self.namespace is not None and not _NAMESPACE.fullmatch(self.namespace):
            raise ZenohSettingsError(f"{ENV_NAMESPACE}: expected key chunks of [A-Za-z0-9_-] separated by '/', "
                                     f"got {self.namespace!r}")
        if self.mode not in MODES:
            raise ZenohSettingsError(f"mode: expected one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("listen", "connect"):
            for endpoint in getattr(self, name):
                _check_endpoint(name, endpoint)
        if self.mode == "client" and not self.connect:
            raise ZenohSettingsError("connect: client mode needs at least one router endpoint, got none")
        if isinstance(self.connect_timeout_ms, bool) or not 0 < self.connect_timeout_ms <= MAX_CONNECT_TIMEOUT_MS:
            raise ZenohSettingsError(f"{ENV_CONNECT_TIMEOUT_MS}: expected milliseconds from 1 to "
                                     f"{MAX_CONNECT_TIMEOUT_MS}, got {self.connect_timeout_ms!r}")

    def to_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` for these settings."""
        config = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        config.insert_json5("scouting/gossip/enabled", "false")
        if self.user is not None:
            config.insert_json5("transport/auth/usrpwd", json.dumps({"user": self.user, "password": self.password}))
        if self.namespace:
            config.insert_json5("namespace", json.dumps(self.namespace))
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
        who = f" user={self.user}" if self.user else " unauthenticated"
        namespace = f" namespace={self.namespace}" if self.namespace else ""
        return f"zenoh {self.mode} listen={listen} connect={connect}{who}{namespace}"

    @property
    def authenticated(self) -> bool:
        """Whether the session authenticates (user/password)."""
        return self.user is not None


def _check_endpoint(name: str, endpoint: str) -> None:
    protocol, separator, address = endpoint.partition("/")
    if not separator or not protocol or ":" not in address:
        raise ZenohSettingsError(f"{name}: endpoint {endpoint!r} is not of the form PROTOCOL/HOST:PORT")
    if protocol in _PORT_PROTOCOLS:   # Zenoh would wait out its timeout on port 99999 (issue 25, item 3)
        port = _split_address(address)[1]
        if port is None or not 0 <= port <= 65535:
            raise ZenohSettingsError(f"{name}: endpoint {endpoint!r}: expected a port from 0 to 65535")


def _split_address(address: str) -> tuple[str, int | None]:
    """``HOST:PORT`` of an endpoint (metadata ``?...`` and configuration ``#...`` removed; an IPv6 host
    without its brackets) -> (host, port), port None when it is not an integer."""
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host, _, port = address.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    return host, int(port) if port.isascii() and port.isdigit() else None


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
    settings = _override(default_settings(role), environ.get(ENV_MODE), environ.get(ENV_LISTEN),
                         environ.get(ENV_CONNECT), environ.get(ENV_CONFIG), environ.get(ENV_CONNECT_TIMEOUT_MS),
                         names=(ENV_MODE, ENV_LISTEN, ENV_CONNECT, ENV_CONNECT_TIMEOUT_MS))
    user = (environ.get(ENV_USER) or "").strip() or None
    password = _password_from_env(environ)
    if user is None and password is not None:
        raise ZenohSettingsError(f"{ENV_PASSWORD}: a password was given without {ENV_USER}")
    if user is not None and password is None:
        raise ZenohSettingsError(f"{ENV_USER}={user!r}: no password ({ENV_PASSWORD} or {ENV_PASSWORD_FILE})")
    namespace = (environ.get(ENV_NAMESPACE) or "").strip() or None
    try:
        return replace(settings, user=user, password=password, namespace=namespace)
    except ZenohSettingsError as error:
        raise ZenohSettingsError(str(error)) from None


def _password_from_env(environ: Mapping[str, str]) -> str | None:
    inline, path = environ.get(ENV_PASSWORD) or None, (environ.get(ENV_PASSWORD_FILE) or "").strip() or None
    if inline is not None and path is not None:
        raise ZenohSettingsError(f"{ENV_PASSWORD} and {ENV_PASSWORD_FILE} are both set: give one")
    if path is None:
        return inline
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except OSError as error:
        raise ZenohSettingsError(f"{ENV_PASSWORD_FILE}={path!r}: cannot read it: {error.strerror}") from None
    except UnicodeDecodeError:
        raise ZenohSettingsError(f"{ENV_PASSWORD_FILE}={path!r}: not a UTF-8 text file") from None
    if not text:
        raise ZenohSettingsError(f"{ENV_PASSWORD_FILE}={path!r}: the file is empty")
    return text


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
        try:   # a missing or malformed file is a configuration error, found before any session opens
            zenoh.Config.from_file(config_file)
        except zenoh.ZError as error:
            raise ZenohSettingsError(f"{ENV_CONFIG}={config_file!r}: {zenoh_error_text(error)}") from None
        changes["config_file"] = config_file
    if connect_timeout_ms is not None and str(connect_timeout_ms).strip():
        try:
            changes["connect_timeout_ms"] = int(connect_timeout_ms)
        except ValueError:
            raise ZenohSettingsError(
                f"{timeout_name}: expected an integer number of milliseconds, got {connect_timeout_ms!r}"
            ) from None
        if not 0 < changes["connect_timeout_ms"] <= MAX_CONNECT_TIMEOUT_MS:
            raise ZenohSettingsError(f"{timeout_name}: expected milliseconds from 1 to {MAX_CONNECT_TIMEOUT_MS}, "
                                     f"got {connect_timeout_ms!r}")
    try:
        return replace(settings, **changes)
    except ZenohSettingsError as error:
        raise ZenohSettingsError(f"{error} (from {mode_name}/{listen_name}/{connect_name})") from None


def add_zenoh_arguments(parser: argparse.ArgumentParser, default: object = None) -> None:
    """Add ``--zenoh-mode``, ``--zenoh-connect`` and ``--zenoh-listen`` (override the environment).
    ``default=argparse.SUPPRESS`` leaves an option not given unset, so that a subcommand's parser does
    not overwrite the value its parent parsed (``vfa-ground --zenoh-connect E status``)."""
    group = parser.add_argument_group("zenoh", "override VFA_ZENOH_MODE / VFA_ZENOH_CONNECT / VFA_ZENOH_LISTEN")
    group.add_argument("--zenoh-mode", choices=MODES, default=default, help="peer (default) or client")
    group.add_argument("--zenoh-connect", default=default, metavar="ENDPOINTS",
                       help="comma-separated endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    group.add_argument("--zenoh-listen", default=default, metavar="ENDPOINTS",
                       help="comma-separated endpoints to listen on ('' for none)")


def settings_from_args(
    args: argparse.Namespace, role: Role | str, environ: Mapping[str, str] | None = None
) -> ZenohSettings:
    """Settings from the role defaults, the environment, then the flags of ``add_zenoh_arguments``."""
    settings = settings_from_env(role, environ)
    settings = _override(settings, getattr(args, "zenoh_mode", None), getattr(args, "zenoh_listen", None),
                         getattr(args, "zenoh_connect", None), None, None,
                         names=("--zenoh-mode", "--zenoh-listen", "--zenoh-connect", "-"))
    require_authentication(settings, insecure=bool(getattr(args, "insecure", False)))
    return settings


UNAUTHENTICATED_WARNING = ("warning: --insecure: the Zenoh session is unauthenticated; any process that reaches "
                           "its endpoints can read, forge telemetry and command (docs/security.md)")


def require_authentication(settings: ZenohSettings, insecure: bool) -> None:
    """Refuse an unauthenticated session unless ``insecure`` (the tool's ``--insecure`` flag)."""
    if settings.authenticated or insecure:
        return
    raise ZenohSettingsError(
        f"{ENV_USER}: no Zenoh credentials (authentication is on by default): give the ground.env that "
        f"`vfa-sitl up --out DIR` writes (`vfa-ground --env DIR/ground.env status`, or `vfa-ground status --env "
        f"DIR/ground.env`), set {ENV_USER} and {ENV_PASSWORD} or {ENV_PASSWORD_FILE}, or pass --insecure")


def zenoh_error_text(error: BaseException) -> str:
    """A Zenoh error's message without the Rust source path it ends with (issue 25, item 8)."""
    return _RUST_SOURCE_PATH.sub("", str(error)).strip().rstrip(".") or type(error).__name__


def check_key_expr(name: str, key_expr: str) -> str:
    """``key_expr`` if Zenoh's parser accepts it; else ``ZenohSettingsError`` naming ``name`` (the
    option or argument) and the value, before any session is opened (issue 25, item 3)."""
    try:
        zenoh.KeyExpr(key_expr)
    except zenoh.ZError as error:
        reason = zenoh_error_text(error).removeprefix(f"Invalid Key Expr `{key_expr}`: ")
        reason = " ".join(reason.split())   # one line, whatever the key held
        raise ZenohSettingsError(f"{name}: {key_expr!r} is not a Zenoh key expression: {reason}") from None
    return key_expr


def _probe(endpoint: str, timeout_s: float = PROBE_TIMEOUT_S) -> tuple[bool | None, str]:
    """Whether something accepts a plain TCP connection at a ``tcp/HOST:PORT`` endpoint: (True, "") if it
    does, (False, why not) if it certainly does not ("nothing listens there", "HOST does not resolve"),
    (None, why it cannot be told) for an endpoint that is not plain TCP or a connection not answered."""
    protocol, _, address = endpoint.partition("/")
    host, port = _split_address(address)
    if protocol != "tcp" or port is None:
        return None, "not a tcp/ endpoint"
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True, ""
    except ConnectionRefusedError:
        return False, "nothing listens there"
    except socket.gaierror:
        return False, f"{host} does not resolve"
    except TimeoutError:   # a firewall, or a slow network: not a certain "no router"
        return None, f"no answer to a TCP connection within {timeout_s:g} s"
    except OSError as error:   # network unreachable, ...
        return False, error.strerror or str(error)


def unreachable_reason(endpoint: str, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """Why nothing can be listening at ``endpoint`` (a plain TCP connection was refused, or its host
    does not resolve), or None when something listens there or it cannot be told (issue 25, item 8)."""
    listening, reason = _probe(endpoint, timeout_s)
    return reason if listening is False else None


def _no_router(settings: ZenohSettings, unreachable: dict[str, str]) -> str:
    if len(unreachable) == 1:
        [(endpoint, reason)] = unreachable.items()
        return f"cannot open {settings.describe()}: no router at {endpoint} ({reason})"
    where = ", ".join(f"{endpoint} ({reason})" for endpoint, reason in unreachable.items())
    return f"cannot open {settings.describe()}: no router at any of {where}"


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session; ``ZenohSessionError`` says why if it fails, naming the settings.

    Client mode (issue 25, item 8): when no router endpoint can be listening (a plain TCP connection
    to each ``tcp/`` one refused), it fails at once (``no router at ...``) rather than after the
    connect timeout; when one listens but Zenoh does not open the session within the timeout, with a
    user, that is an authentication refusal (``authentication refused for user X at ...``)."""
    if settings.mode == "client":
        unreachable = {endpoint: reason for endpoint in settings.connect
                       if (reason := unreachable_reason(endpoint)) is not None}
        if len(unreachable) == len(settings.connect):
            raise ZenohSessionError(_no_router(settings, unreachable))
    try:
        return zenoh.open(settings.to_config())
    except zenoh.ZError as error:
        raise ZenohSessionError(_open_failure(settings, error)) from None


def _open_failure(settings: ZenohSettings, error: zenoh.ZError) -> str:
    """Why ``zenoh.open`` failed, in words: no router, an authentication refusal, or Zenoh's own text."""
    cannot = f"cannot open {settings.describe()}"
    if settings.mode == "client":
        probes = {endpoint: _probe(endpoint) for endpoint in settings.connect}
        listening = [endpoint for endpoint, (up, _) in probes.items() if up]
        if all(up is False for up, _ in probes.values()):
            return _no_router(settings, {endpoint: reason for endpoint, (_, reason) in probes.items()})
        waited = f"{settings.connect_timeout_ms / 1000:g} s"
        if listening and settings.user is not None:
            return (f"{cannot}: authentication refused for user {settings.user} at {', '.join(listening)} (wrong "
                    f"user or password?): the router listens but did not open the session within {waited}")
        if listening:
            return (f"{cannot}: the router at {', '.join(listening)} listens but did not open an unauthenticated "
                    f"session within {waited}: does it require a user and password ({ENV_USER}, {ENV_PASSWORD})?")
    return f"{cannot}: {zenoh_error_text(error)}"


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
    blocking (real time: a deadline never waits for a subscriber). ``lossless`` uses BLOCK instead:
    a slow subscriber (the logger on a busy machine) holds the publisher until it catches up, so
    that nothing is lost (lockstep: simulation time waits, the log stays complete). Failures are
    counted in ``failed``, not raised, so that telemetry cannot stop a control step. Thread-safe.
    """

    def __init__(self, session: zenoh.Session, topic: Topic, lossless: bool = False) -> None:
        self.topic = topic
        congestion = zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP
        self._publisher = session.declare_publisher(
            topic.key, encoding=encoding_for(topic.message_type), congestion_control=congestion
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
