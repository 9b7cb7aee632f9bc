"""`can-hil` command line: simulate, report, design, analyze, run, ecu, dump, ..."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from can_hil import commands
from can_hil.errors import DivergenceError, InputError
from can_hil.version import __version__


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="can-hil", description=__doc__)
    ap.add_argument("--version", action="version", version=f"can-hil {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    for module in commands.load():
        module.add_subparser(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return int(a.func(a) or 0)
    except InputError as exc:
        print(f"can-hil: error: {exc}", file=sys.stderr)
        return 2
    except DivergenceError as exc:
        print(f"can-hil: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("can-hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `can-hil dump log | head`: the reader left, not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
