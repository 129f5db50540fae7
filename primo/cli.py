"""The ``primo`` command line."""
from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("primo: command line under construction", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
