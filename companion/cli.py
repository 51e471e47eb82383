"""``companion`` command line (the service and mission commands arrive with later issues)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="companion", description="Moving-platform landing companion app")
    p.add_subparsers(dest="cmd")
    args = p.parse_args(argv)
    if args.cmd is None:
        p.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
