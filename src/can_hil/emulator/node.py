"""What every bus node shares: the run's time base and its start/stop protocol.

The bench (can-hil run, or any tool) broadcasts RunControl START; scene time 0
is LEAD_S after that frame, on each node's CLOCK_MONOTONIC.  RUNNING frames
follow every second with the scene time; STOP or ABORT ends the run.  A node
started by hand therefore needs no shared clock other than the bus itself.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from can_hil.can import frames as fr
from can_hil.can.frames import LEAD_S

START_TIMEOUT_S = 60.0


class RunStopped(Exception):
    """STOP or ABORT received."""


def ready(role: str) -> None:
    """Tell a supervising process this node is on the bus and waiting for START.

    The DBC is parsed first: a shaper that parsed it at its first frame delivered
    the run's first samples of all four corners 15-35 ms late.  Then everything
    start-up made (modules, the DBC, numba's compiled kernels: ~125,000 objects in
    an actuator ECU) is frozen out of the cyclic garbage collector, whose full
    passes over it took ~130 ms on a loaded 2-core host, inside the 1 kHz loop."""
    fr.warm()
    gc.collect()
    gc.freeze()
    print(f"READY {role}", flush=True)


LOGGER = logging.getLogger("can_hil.emulator")


def _handler() -> None:
    """A node's diagnostics go to its stderr (logs/<role>.log) as "[role] message"; a
    program that configures `can_hil.emulator` itself keeps its own handlers.  Level:
    CAN_HIL_LOG_LEVEL (default INFO)."""
    if LOGGER.handlers:
        return
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("[%(role)s] %(message)s"))
    LOGGER.addHandler(h)
    LOGGER.setLevel(os.environ.get("CAN_HIL_LOG_LEVEL", "INFO").upper())
    LOGGER.propagate = False


def log(role: str, msg: str, level: int = logging.INFO) -> None:
    """One diagnostic line of node `role` through logging (logger can_hil.emulator)."""
    _handler()
    LOGGER.log(level, msg, extra={"role": role})


def run_control(d: fr.Decoded) -> fr.RunState | None:
    if d.ok and d.name == fr.RUN_CONTROL:
        return fr.RunState(int(d["RunState"]))
    return None


def rx_monotonic(msg: can.Message) -> float:
    """Reception time of `msg` on CLOCK_MONOTONIC.

    Uses the interface's receive timestamp (wall clock, taken by the kernel on
    socketcan and udp_multicast) so every node dates the same frame alike,
    whatever its own wake-up latency; falls back to now() if it is implausible.
    """
    offset, wall = wall_minus_monotonic()
    ts = msg.timestamp
    if ts and 0.0 <= wall - ts < 1.0:
        return ts - offset
    return wall - offset


def wall_minus_monotonic(tries: int = 8) -> tuple[float, float]:
    """(CLOCK_REALTIME - CLOCK_MONOTONIC, wall time now), both s.

    The two clocks cannot be read at once: a process descheduled between the
    reads (tens of ms in a busy guest) would shift every time it converts by
    as much.  So the monotonic read is bracketed by two wall reads and the
    tightest of a few brackets is kept."""
    best = (float("inf"), 0.0, 0.0)
    for _ in range(tries):
        w1 = time.time()
        m = time.monotonic()
        w2 = time.time()
        if w2 - w1 < best[0]:
            best = (w2 - w1, 0.5 * (w1 + w2) - m, w2)
        if w2 - w1 < 50e-6:
            break
    return best[1], best[2]


def wait_for_start(
    bus: can.BusABC, timeout: float = START_TIMEOUT_S, clock: Any = None
) -> tuple[float, int]:
    """Block until RunControl START (or RUNNING, to join a run under way).

    Returns (t0 on CLOCK_MONOTONIC, or on `clock`'s time, run id): START means scene
    time 0 is LEAD_S later; RUNNING carries the current scene time.  The timeout is
    real time on either clock.
    """
    rx_time = rx_monotonic if clock is None else clock.rx
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.5))
        if msg is None:
            continue
        rx = rx_time(msg)
        d = fr.decode(msg)
        st = run_control(d)
        if st == fr.RunState.START:
            return rx + LEAD_S, int(d["RunId"])
        if st == fr.RunState.RUNNING:
            return rx - float(d["SceneTime"]), int(d["RunId"])
        if st in (fr.RunState.STOP, fr.RunState.ABORT):
            raise RunStopped(st.name)
    raise TimeoutError(f"no RunControl START within {timeout:.0f} s")


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """An OSError inside names `path` (a write to an open file, ENOSPC on a full disk,
    carries no file name of its own), so the node's error line says which file."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None or exc.errno is None:
            raise
        raise OSError(exc.errno, exc.strerror, str(path)) from exc


def write_json(path: Path, obj: dict[str, Any]) -> None:
    """Write atomically (a temporary file renamed): a node killed mid-write (a fault
    injection) leaves its previous record, never a truncated one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with writing(path):
        tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)
