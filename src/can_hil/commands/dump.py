"""`can-hil dump`: decode a bus log (candump, ASC, BLF, TRC, ...) or live traffic via the DBC."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from can_hil.commands.options import LOG_HELP


def run(a: argparse.Namespace) -> int:
    from can_hil.can.dump import dump_live, dump_log
    from can_hil.commands.options import check_count, check_positive

    check_positive("--h", a.h, 10.0)
    check_count("--limit", a.limit)
    if a.log:
        return dump_log(Path(a.log), a.h, a.limit)
    return dump_live(a.h, a.limit)


def add_subparser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("dump", help="decode a bus log (or live traffic) through the DBC")
    p.add_argument("log", nargs="?", help=f"bus log; omit for live traffic. {LOG_HELP}")
    p.add_argument("--h", type=float, default=0.02, help="sampling period (s) for delays")
    p.add_argument("--limit", type=int, help="stop after N frames")
    p.set_defaults(func=run)
    return p
