"""Regenerate everything in ``proto/generated/`` from the sources in ``proto/``.

``python -m proto.generate`` writes, from ``proto/vfa.xml`` (MAVLink dialect, includes
``common.xml``) and ``proto/vfa.proto`` (protobuf schemas, package ``vfa``):

- ``vfa_mavlink.py``: the MAVLink 2 Python module, by pymavlink's own generator (mavgen);
- ``vfa_pb2.py`` and ``vfa_pb2.pyi``: the protobuf module and its type stub, by protoc as
  bundled with grpcio-tools;
- ``generators.json``: the versions of the two generators, so that a check can tell a stale
  generated file from a generator upgrade.

``python -m proto.generate --check`` regenerates into a temporary directory and exits 1 if any
committed file differs. Generated files are never edited by hand.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from importlib import metadata
from pathlib import Path

PROTO_DIR = Path(__file__).resolve().parent
GENERATED_DIR = PROTO_DIR / "generated"
MAVLINK_DIALECT_XML = PROTO_DIR / "vfa.xml"
PROTOBUF_SOURCE = PROTO_DIR / "vfa.proto"

MAVLINK_MODULE_NAME = "vfa_mavlink.py"
PROTOBUF_MODULE_NAMES = ("vfa_pb2.py", "vfa_pb2.pyi")
GENERATOR_VERSIONS_NAME = "generators.json"
GENERATED_FILE_NAMES = (MAVLINK_MODULE_NAME, *PROTOBUF_MODULE_NAMES, GENERATOR_VERSIONS_NAME)


class GenerationError(RuntimeError):
    """A generator failed; the message says which one and why."""


def generator_versions() -> dict[str, str]:
    """Versions of the installed generators (pymavlink for mavgen, grpcio-tools for protoc)."""
    return {
        "pymavlink": metadata.version("pymavlink"),
        "grpcio-tools": metadata.version("grpcio-tools"),
    }


def generate_mavlink(out_dir: Path) -> Path:
    """Run mavgen (MAVLink 2, Python 3, XML validated) on ``vfa.xml``; return the module path."""
    from pymavlink.generator import mavgen, mavparse

    out_path = out_dir / MAVLINK_MODULE_NAME
    options = mavgen.Opts(
        str(out_path),
        wire_protocol=mavparse.PROTOCOL_2_0,
        language="Python3",
        validate=True,
        strict_units=False,
    )
    generator_output = io.StringIO()
    try:
        with contextlib.redirect_stdout(generator_output):
            succeeded = mavgen.mavgen(options, [str(MAVLINK_DIALECT_XML)])
    except SystemExit as exit_request:  # mavgen calls exit(1) when validation fails
        raise GenerationError(
            f"mavgen rejected {MAVLINK_DIALECT_XML} (exit {exit_request.code}):\n{generator_output.getvalue()}"
        ) from None
    if not succeeded or not out_path.is_file():
        raise GenerationError(f"mavgen failed on {MAVLINK_DIALECT_XML}:\n{generator_output.getvalue()}")
    return out_path


def generate_protobuf(out_dir: Path) -> list[Path]:
    """Run protoc (from grpcio-tools) on ``vfa.proto``; return the module and stub paths."""
    from grpc_tools import protoc

    arguments = [
        "grpc_tools.protoc",
        f"--proto_path={PROTO_DIR}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        str(PROTOBUF_SOURCE),
    ]
    exit_code = protoc.main(arguments)
    if exit_code != 0:
        raise GenerationError(f"protoc failed on {PROTOBUF_SOURCE} with exit code {exit_code}")
    return [out_dir / name for name in PROTOBUF_MODULE_NAMES]


def write_generator_versions(out_dir: Path) -> Path:
    """Record the generator versions next to the generated files."""
    out_path = out_dir / GENERATOR_VERSIONS_NAME
    out_path.write_text(json.dumps(generator_versions(), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return out_path


def generate_all(out_dir: Path = GENERATED_DIR) -> list[Path]:
    """Generate every file of ``GENERATED_FILE_NAMES`` into ``out_dir``; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [generate_mavlink(out_dir), *generate_protobuf(out_dir), write_generator_versions(out_dir)]
    return written


def differing_files(committed_dir: Path = GENERATED_DIR) -> list[str]:
    """Regenerate into a temporary directory; names of files that differ from ``committed_dir``."""
    with tempfile.TemporaryDirectory(prefix="vfa-generate-") as scratch:
        scratch_dir = Path(scratch)
        generate_all(scratch_dir)
        differing = []
        for name in GENERATED_FILE_NAMES:
            committed = committed_dir / name
            if not committed.is_file() or committed.read_bytes() != (scratch_dir / name).read_bytes():
                differing.append(name)
        return differing


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate, or with ``--check`` verify the committed files."""
    parser = argparse.ArgumentParser(prog="python -m proto.generate", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=GENERATED_DIR, help="output directory (default: %(default)s)")
    parser.add_argument("--check", action="store_true", help="compare with the committed files, write nothing")
    args = parser.parse_args(argv)
    try:
        if args.check:
            stale = differing_files(args.out)
            if stale:
                print(f"stale generated files in {args.out}: {', '.join(stale)}; run python -m proto.generate",
                      file=sys.stderr)
                return 1
            print(f"{args.out}: up to date ({', '.join(GENERATED_FILE_NAMES)})")
            return 0
        for path in generate_all(args.out):
            print(f"wrote {path}")
    except GenerationError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
