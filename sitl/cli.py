"""`vfa-sitl`: the launcher (scenario runs in-process or across the real SITL processes)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("vfa-sitl: not available yet (the SITL launcher arrives with the controller and SITL issues)",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
