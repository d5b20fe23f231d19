"""One isolated, authenticated SITL session (project issue 10, "Isolation", "Zenoh authentication",
"MAVLink"; threat model docs/security.md).

A session is what one ``vfa-sitl run`` / ``up`` (or one test) owns and nobody else reaches:

- an id (``s`` + 8 hexadecimal digits) and the Zenoh key namespace ``sitl/<id>`` (Zenoh prefixes
  every key on the wire; the processes and the MCAP keep ``vfa/...``);
- its own Zenoh router (``sitl.router``) on a free loopback port, no scouting, with a fresh
  password per role and the ACL of ``proto.zenoh_access``;
- a fresh MAVLink 2 signing key (unless ``VFA_MAVLINK_KEY`` is given);
- a private directory (mode 0700) holding the router's configuration and dictionary and one
  password file per role (mode 0600).

``environment(role)`` is what a child process of that role gets (client mode to the router, its
user, the path of its password file, the namespace, the signing key); ``write_ground_env(path)``
writes the ground CLI's variables (mode 0600). ``insecure=True`` (``--insecure``): the router is
open (no authentication, no ACL) and MAVLink unsigned, still on its own port and namespace.
"""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
import time
from pathlib import Path

from proto import mavlink_link, zenoh_access
from proto.zenoh_access import AccessRole
from proto.zenoh_session import (
    ENV_CONNECT,
    ENV_CONNECT_TIMEOUT_MS,
    ENV_LISTEN,
    ENV_MODE,
    ENV_NAMESPACE,
    ENV_PASSWORD,
    ENV_PASSWORD_FILE,
    ENV_USER,
    ZenohSettings,
    free_loopback_port,
    loopback_endpoint,
)
from sitl.router import count_auth_refusals

ROUTER_READY_TIMEOUT_S = 20.0
NAMESPACE_PREFIX = "sitl"
ENV_PREFIXES_REPLACED = ("VFA_ZENOH_", "VFA_MAVLINK_KEY")


class SessionError(RuntimeError):
    """The session's router could not be started; the message says why."""


def write_file(path: Path, text: str, mode: int) -> None:
    """Write ``text`` to ``path`` created as 0600 (never readable by others while it is written),
    then set ``mode``."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w", encoding="utf-8") as stream:
        stream.write(text)
    os.chmod(path, mode)


def new_session_id() -> str:
    """``s`` + 8 random hexadecimal digits."""
    return "s" + secrets.token_hex(4)


class SitlSession:
    """The router, credentials, namespace and signing key of one session (a context manager)."""

    def __init__(self, directory: Path, insecure: bool = False, signing_key_hex: str | None = None,
                 session_id: str | None = None) -> None:
        self.session_id = session_id or new_session_id()
        self.namespace = f"{NAMESPACE_PREFIX}/{self.session_id}"
        self.insecure = insecure
        self.directory = Path(directory).resolve()
        self.router_port = free_loopback_port()
        self.passwords = {} if insecure else zenoh_access.new_passwords()
        key = signing_key_hex if signing_key_hex is not None else os.environ.get(mavlink_link.ENV_SIGNING_KEY, "")
        self.signing_key_given = bool(key.strip())
        self.signing_key_hex = None if insecure else (key.strip() or secrets.token_hex(mavlink_link.SIGNING_KEY_BYTES))
        if self.signing_key_hex is not None:
            mavlink_link.parse_signing_key(self.signing_key_hex)   # a malformed VFA_MAVLINK_KEY fails here
        self.router: subprocess.Popen | None = None

    # -- files -------------------------------------------------------------------------------
    @property
    def secrets_dir(self) -> Path:
        return self.directory / "session"

    def password_file(self, role: AccessRole | str) -> Path:
        return self.secrets_dir / f"zenoh-{AccessRole(role).value}.password"

    @property
    def router_log_path(self) -> Path:
        return self.secrets_dir / "router.log"

    @property
    def endpoint(self) -> str:
        return loopback_endpoint(self.router_port)

    def _write_private(self, path: Path, text: str) -> None:
        write_file(path, text, 0o600)

    # -- router ------------------------------------------------------------------------------
    def start(self) -> SitlSession:
        """Write the credentials and start the router; returns once it accepts connections."""
        self.secrets_dir.mkdir(parents=True, exist_ok=True)
        os.chmod(self.secrets_dir, 0o700)
        dictionary = None
        if not self.insecure:
            dictionary = self.secrets_dir / "zenoh-users.txt"
            self._write_private(dictionary, zenoh_access.dictionary_text(self.passwords))
            for role, password in self.passwords.items():
                self._write_private(self.password_file(role), password + "\n")
        config = zenoh_access.router_config([self.endpoint], self.namespace,
                                            None if dictionary is None else str(dictionary), None)
        config_path = self.secrets_dir / "router.json5"
        self._write_private(config_path, zenoh_access.router_config_json(config))
        environment = {k: v for k, v in os.environ.items() if not k.startswith(ENV_PREFIXES_REPLACED)}
        environment.pop("RUST_LOG", None)
        log = self.router_log_path.open("wb")   # Zenoh's log goes to stdout: both streams to one file
        self.router = subprocess.Popen([sys.executable, "-m", "sitl.router", str(config_path)], env=environment,
                                       stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                       start_new_session=True)
        log.close()
        deadline = time.monotonic() + ROUTER_READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.router.poll() is not None:
                raise SessionError(f"the session's Zenoh router exited with {self.router.returncode}: "
                                   f"{self.router_log()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.router_port), timeout=0.5):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise SessionError(f"the session's Zenoh router did not listen on {self.endpoint} within "
                           f"{ROUTER_READY_TIMEOUT_S:g} s")

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the router (SIGTERM, then SIGKILL)."""
        router, self.router = self.router, None
        if router is None or router.poll() is not None:
            return
        router.terminate()
        try:
            router.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait(timeout=timeout_s)

    def router_log(self) -> str:
        path = self.router_log_path
        return path.read_text(errors="replace") if path.exists() else ""

    def __enter__(self) -> SitlSession:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- what the processes get --------------------------------------------------------------
    def zenoh_variables(self, role: AccessRole | str) -> dict[str, str]:
        """The ``VFA_ZENOH_*`` variables of ``role``: client of the router, credentials, namespace."""
        variables = {ENV_MODE: "client", ENV_CONNECT: self.endpoint, ENV_LISTEN: "", ENV_NAMESPACE: self.namespace,
                     ENV_CONNECT_TIMEOUT_MS: "10000"}
        if not self.insecure:
            variables[ENV_USER] = AccessRole(role).value
            variables[ENV_PASSWORD_FILE] = str(self.password_file(role))
        return variables

    def environment(self, role: AccessRole | str, base: dict[str, str] | None = None) -> dict[str, str]:
        """The environment of a child process of ``role`` (the parent's, without its Zenoh and key
        variables, plus this session's)."""
        base = dict(os.environ if base is None else base)
        environment = {k: v for k, v in base.items() if not k.startswith(ENV_PREFIXES_REPLACED)}
        environment.update(self.zenoh_variables(role))
        if self.signing_key_hex is not None and AccessRole(role) in (AccessRole.FSW, AccessRole.SIM):
            environment[mavlink_link.ENV_SIGNING_KEY] = self.signing_key_hex
        environment["PYTHONUNBUFFERED"] = "1"
        return environment

    def settings(self, role: AccessRole | str = AccessRole.GROUND, password: str | None = None) -> ZenohSettings:
        """Settings to open a session of ``role`` in this process (tests, the launcher's ground client);
        ``password`` overrides the role's (to test a wrong one)."""
        if self.insecure:
            return ZenohSettings(mode="client", connect=(self.endpoint,), namespace=self.namespace)
        return ZenohSettings(mode="client", connect=(self.endpoint,), namespace=self.namespace,
                             user=AccessRole(role).value,
                             password=self.passwords[AccessRole(role)] if password is None else password)

    def write_ground_env(self, path: Path) -> Path:
        """``path`` (mode 0600): the ground CLI's variables, inline password (``vfa-ground --env PATH``)."""
        variables = self.zenoh_variables(AccessRole.GROUND)
        variables.pop(ENV_PASSWORD_FILE, None)
        if not self.insecure:
            variables[ENV_PASSWORD] = self.passwords[AccessRole.GROUND]
        lines = [f"# vfa-sitl session {self.session_id}: `vfa-ground --env {path} status`, or `set -a; . {path}; "
                 f"set +a`", *(f"{name}={value}" for name, value in variables.items())]
        self._write_private(path, "\n".join(lines) + "\n")
        return path

    def describe(self) -> dict[str, object]:
        """What a summary says about the session."""
        return {"session_id": self.session_id, "namespace": self.namespace, "router": self.endpoint,
                "zenoh_authentication": not self.insecure, "zenoh_acl": not self.insecure,
                "signing": self.signing_key_hex is not None, "signing_key_given": self.signing_key_given,
                "auth_refused": count_auth_refusals(self.router_log())}


COMPOSE_NAMESPACE = f"{NAMESPACE_PREFIX}/compose"
COMPOSE_SECRETS_IN_CONTAINER = "/run/secrets"


def write_deployment_secrets(directory: Path, namespace: str = COMPOSE_NAMESPACE,
                             listen: str = "tcp/0.0.0.0:7447") -> list[Path]:
    """Fresh credentials for a deployment (``vfa-sitl secrets DIR``; compose reads them as Docker
    secrets): the MAVLink key, one Zenoh password per role, the router's user dictionary and its
    configuration (auth, ACL of ``proto.zenoh_access``, no scouting, no REST). The directory is mode
    0700 (nobody else on the host gets in); the files are 0644 so that the containers' unprivileged
    user can read the bind-mounted secrets. Existing files are replaced (key rotation: rerun, then
    ``docker compose up`` again)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    passwords = zenoh_access.new_passwords()
    files = {"mavlink.key": secrets.token_hex(mavlink_link.SIGNING_KEY_BYTES) + "\n",
             "zenoh-users.txt": zenoh_access.dictionary_text(passwords),
             **{f"zenoh-{role.value}.password": password + "\n" for role, password in passwords.items()}}
    config = zenoh_access.router_config([listen], namespace, f"{COMPOSE_SECRETS_IN_CONTAINER}/zenoh_users", None)
    files["zenoh-router.json5"] = zenoh_access.router_config_json(config)
    written = []
    for name, text in files.items():
        path = directory / name
        write_file(path, text, 0o644)
        written.append(path)
    return written
