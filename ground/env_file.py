"""The ``--env FILE`` of ``vfa-ground``: a session's ground.env (``vfa-sitl up`` writes ``DIR/ground.env``),
``VFA_ZENOH_NAME=VALUE`` lines, read into the environment the Zenoh settings are taken from
(``proto.zenoh_session.settings_from_args``). Blank lines and ``#`` comments are skipped; any other line
that is not a ``VFA_ZENOH_*`` assignment fails loudly, naming the file and the line.
"""

from __future__ import annotations

import os
from pathlib import Path


class EnvFileError(ValueError):
    """The ``--env`` file cannot be read or has a line that is not ``VFA_ZENOH_NAME=VALUE``."""


def read_env_file(path: str) -> dict[str, str]:
    """The ``VFA_ZENOH_*`` variables of an env file (``vfa-sitl up`` writes ``DIR/ground.env``)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise EnvFileError(f"--env {path}: cannot read it: {error.strerror}") from None
    except UnicodeDecodeError:
        raise EnvFileError(f"--env {path}: not a UTF-8 text file of VFA_ZENOH_NAME=VALUE lines") from None
    variables: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, separator, value = line.partition("=")
        if not separator or not name.startswith("VFA_ZENOH_"):
            raise EnvFileError(f"--env {path}: line {number}: expected VFA_ZENOH_NAME=VALUE, got {line[:40]!r}")
        variables[name.strip()] = value.strip()
    return variables


def session_environment(env_path: str | None) -> dict[str, str]:
    """The environment to take the Zenoh settings from: the process's, with its ``VFA_ZENOH_*``
    variables replaced by those of ``env_path`` when one is given (``--env``)."""
    environment = dict(os.environ)
    if env_path:
        environment = {k: v for k, v in environment.items() if not k.startswith("VFA_ZENOH_")}
        environment.update(read_env_file(env_path))
    return environment
