"""`vfa-ground` command line."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("vfa-ground: not available yet", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
