"""Where vfa-sitl keeps what it computes once: the gain tables (``fsw.gain_cache``) and the machine
code of the compiled kernels (project issue 11: "JIT compilation is cached on disk").

- ``cache_root()``: ``$VFA_CACHE_DIR``, else ``<platform cache directory>/vfa-sitl`` (the platform
  cache directory: ``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux and other POSIX systems,
  ``~/Library/Caches`` on macOS, ``%LOCALAPPDATA%`` on Windows).
- ``jit_cache_dir()``: ``$VFA_JIT_CACHE_DIR``, else ``cache_root()/jit``; below it one directory per
  kernel source version (:func:`jit_source_key`).

numba's own cache checks only the source file of the function it loads, not the functions it
inlined from other modules (the closed loop inlines the plant and the controller), so an edited
kernel module could be run from a stale cache entry. Keying the directory by the text of every
kernel module, the numba version and the Python version rules that out.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

#: Environment variable overriding the vfa-sitl cache directory.
CACHE_DIR_ENV = "VFA_CACHE_DIR"
#: Environment variable overriding where compiled kernels are cached (the tests share the user's).
JIT_CACHE_DIR_ENV = "VFA_JIT_CACHE_DIR"
#: The modules of compiled kernels, relative to the repository root: their text keys the JIT cache.
#: proto/aircraft_state.py is there because the kernels compile its index constants in.
# Every source numba compiles or inlines: the kernels, and since issue 26 the one model definition the plant
# kernels compile (simulator/model.py, atmosphere.py, gust.py) and the controller-state layout.
KERNEL_MODULES = ("simulator/kernels.py", "simulator/model.py", "simulator/atmosphere.py", "simulator/gust.py",
                  "fsw/control/kernels.py", "fsw/control/controller_state.py", "sitl/run/compiled_loop.py",
                  "proto/aircraft_state.py")
_ROOT = Path(__file__).resolve().parents[1]


def platform_cache_home() -> Path:
    """The user's cache directory: %LOCALAPPDATA% (Windows), ~/Library/Caches (macOS), else
    $XDG_CACHE_HOME if it is an absolute path, else ~/.cache (XDG Base Directory Specification)."""
    if sys.platform == "win32":
        local = os.environ.get("LOCALAPPDATA")
        return Path(local) if local else Path.home() / "AppData" / "Local"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"


def cache_root() -> Path:
    """The vfa-sitl cache directory: $VFA_CACHE_DIR, else <platform cache directory>/vfa-sitl."""
    override = os.environ.get(CACHE_DIR_ENV)
    return Path(override).expanduser() if override else platform_cache_home() / "vfa-sitl"


def jit_source_key() -> str:
    """sha256 (16 hex digits) of the kernel modules' text, the numba version and the Python version."""
    import numba

    digest = hashlib.sha256()
    for name in KERNEL_MODULES:
        digest.update(name.encode() + b"\0" + (_ROOT / name).read_bytes() + b"\0")
    digest.update(f"numba {numba.__version__}; python {sys.version}".encode())
    return digest.hexdigest()[:16]


def jit_cache_dir() -> Path:
    """The directory numba caches the kernels of this source version in."""
    override = os.environ.get(JIT_CACHE_DIR_ENV)
    base = Path(override).expanduser() if override else cache_root() / "jit"
    return base / jit_source_key()


def configure_jit_cache() -> Path:
    """Point numba's cache at :func:`jit_cache_dir` (call before the kernels are decorated; every
    kernel module does, at import). Returns the directory."""
    import numba

    directory = jit_cache_dir()
    if numba.config.CACHE_DIR != str(directory):
        numba.config.CACHE_DIR = str(directory)
    return directory
