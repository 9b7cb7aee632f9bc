"""`can-hil busload`: frames per second and bus load of a bus log (candump, ASC, BLF, TRC, ...)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from can_hil import jsonsafe
from can_hil.commands.options import LOG_HELP


def run(a: argparse.Namespace) -> int:
    from can_hil.can import buslog
    from can_hil.can import frames as fr
    from can_hil.commands.options import check_positive
    from can_hil.errors import InputError

    check_positive("--bitrate", a.bitrate, 1e7)
    check_positive("--h", a.h, 10.0)
    check_positive("--data-bitrate", a.data_bitrate, 1e7)
    p = Path(a.log)
    if not p.is_file():
        raise InputError(f"no such log file: {p}")
    log = buslog.read(p)
    d = buslog.busload(log, a.bitrate, a.data_bitrate)
    rel = len(log.released)
    # the sensor's heartbeats carry the index of the latest sampling instant
    cur = [int(dd["CurrentSeq"]) for _, _, dd in log.frames if dd.ok and dd.name == fr.SENSOR_ALIVE]
    sampled = max(cur) + 1 if cur else None
    d["released_samples"] = rel
    d["share_of_samples_released"] = rel / sampled if sampled else None
    if a.json:
        print(jsonsafe.dumps(d))
        return 0
    print(
        f"{p}: {d['frames']} frames over {d.get('span_s', 0):.2f} s at "
        f"{a.bitrate / 1e3:.0f} kbit/s ({buslog.BITS_PER_FRAME} bits/frame before stuffing)"
        + (
            f"; {d['fd_frames']} CAN FD frames, data phase at {a.data_bitrate / 1e6:g} Mbit/s"
            if d.get("fd_frames")
            else ""
        )
    )
    for k, v in d.get("frames_per_s", {}).items():
        print(f"  {k:<24} {v:8.1f} frames/s  {d['bus_load_percent'][k]:6.3f} % load")
    print(f"  total bus load {d.get('total_bus_load_percent', 0):.3f} %")
    if d["share_of_samples_released"] is not None:
        print(
            f"  samples released: {rel} of {sampled} (latest heartbeat CurrentSeq + 1) "
            f"({100 * d['share_of_samples_released']:.1f} %)"
        )
    return 0


def add_subparser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("busload", help="frames per second and bus load of a bus log")
    p.add_argument("log", help=LOG_HELP)
    p.add_argument("--bitrate", type=float, default=500_000.0, help="bit/s")
    p.add_argument("--h", type=float, default=0.02, help="sampling period (s)")
    p.add_argument(
        "--data-bitrate", type=float, default=2e6, help="CAN FD data-phase bit/s (FD frames)"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)
    return p
