"""The single `spacedex` command. Sub-commands are added as the parts land."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("spacedex: sub-commands are being built; see README.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
