"""Stall monitor: an independent witness of when this machine could not run the rig on time.

A real-time loop can be late for two reasons: its own code (a bug, a slow
step) or the machine (another load, a hypervisor holding a virtual CPU).  Only the
first is ours to fix.  One monitor process per CPU, pinned to it at the run's
highest SCHED_FIFO priority (above the shaper), sleeps a fixed period in a
loop and records every wake-up later than threshold, as rt-tests'
cyclictest does, but with the wall-clock interval
of each stall, so a late bus frame in the candump log can be matched to
the stall that made it late (`explain`).  A frame late by more than the
stalls that held it back is the shaper's fault and stays unexplained.

Measured interval: the monitor was due at `target` and ran at `woke`; no task
at its priority or lower could run in [target, woke].  A stall of length L is
seen as at least L - period (the first target after it began), so `explain`
allows one period of slack.  Where no monitor can see the stalls (the UML
guest of the vcan tier), `from_shaper_log` makes the shaper's own timing
record the witness instead.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.emulator.node import log, ready, wall_minus_monotonic, write_json
from can_hil.emulator.realtime import try_realtime
from can_hil.emulator.resources import die_with_parent
from can_hil.errors import InputError

PERIOD_S = 0.002  # s, default loop period (CAN_HIL_STALLMON_PERIOD_S overrides)
THRESHOLD_S = 0.001  # lateness (s) recorded as a stall
FILE = "stalls.json"


def enabled() -> bool:
    """CAN_HIL_STALLMON=0 turns the monitor off (default on)."""
    return os.environ.get("CAN_HIL_STALLMON", "1").strip() != "0"


class _Stop:
    flag = False

    @classmethod
    def handler(cls, signum, frame):  # noqa: ARG003
        cls.flag = True


def _loop(period: float, threshold: float) -> dict:
    """One CPU's monitor loop, until SIGTERM or SIGINT."""
    offset, _ = wall_minus_monotonic()
    stalls: list[tuple[float, float]] = []
    loops = 0
    target = time.monotonic() + period
    while not _Stop.flag:
        left = target - time.monotonic()
        if left > 0:
            time.sleep(left)
        woke = time.monotonic()
        loops += 1
        if woke - target > threshold:
            stalls.append((target + offset, woke + offset))
        # after a stall, the next target is the first period boundary ahead
        target += period * max(1, int((woke - target) // period) + 1)
    return {"loops": loops, "stalls": stalls}


def merge(intervals: np.ndarray) -> np.ndarray:
    """The union of intervals (n, 2) as sorted, disjoint intervals."""
    iv = np.asarray(intervals, dtype=float).reshape(-1, 2)
    if len(iv) == 0:
        return iv
    iv = iv[np.argsort(iv[:, 0])]
    out = [list(iv[0])]
    for a, b in iv[1:]:
        if a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return np.array(out)


def default_period() -> float:
    """CAN_HIL_STALLMON_PERIOD_S (s), else PERIOD_S."""
    v = os.environ.get("CAN_HIL_STALLMON_PERIOD_S", "").strip()
    try:
        p = float(v) if v else PERIOD_S
    except ValueError:
        p = float("nan")
    if not p > 0:
        raise InputError(f"CAN_HIL_STALLMON_PERIOD_S must be seconds > 0, not {v!r}")
    return p


def run_stallmon(out: Path, period: float | None = None, threshold: float = THRESHOLD_S) -> int:
    """One monitor process pinned to each CPU this process may use (a hypervisor
    stalls one virtual CPU at a time, which a monitor on another does not see), until
    SIGTERM or SIGINT; then out/stalls.json.

    stalls.json: period_s, threshold_s, loops, sched_fifo, cpus, per_cpu counts and
    stalls = [[start, end], ...], the union over the CPUs, in wall-clock seconds
    (the candump time base): some CPU could not run its monitor in each."""
    period = default_period() if period is None else period
    if not period > 0 or not threshold > 0:
        raise InputError(
            f"stall monitor period and threshold must be > 0 s, not {period}, {threshold}"
        )
    signal.signal(signal.SIGTERM, _Stop.handler)
    signal.signal(signal.SIGINT, _Stop.handler)
    rt = try_realtime("stallmon")
    cpus = sorted(os.sched_getaffinity(0))
    kids: dict[int, tuple[int, int]] = {}
    parent = os.getpid()
    for cpu in cpus:
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: pinned, loops, reports through the pipe
            os.close(r)
            try:
                die_with_parent(parent)  # the death signal is not inherited through fork
                os.sched_setaffinity(0, {cpu})
                with os.fdopen(w, "w") as f:
                    json.dump(_loop(period, threshold), f)
            finally:
                os._exit(0)
        os.close(w)
        kids[cpu] = (pid, r)
    ready("stallmon")
    while not _Stop.flag:
        time.sleep(0.1)
    per_cpu: dict[str, dict[str, Any]] = {}
    every: list[list[float]] = []
    loops = 0
    for cpu, (pid, r) in kids.items():
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        with os.fdopen(r) as f:
            text = f.read()
        os.waitpid(pid, 0)
        res: dict[str, Any] = json.loads(text) if text else {"loops": 0, "stalls": []}
        lost = [b - a for a, b in res["stalls"]]
        per_cpu[str(cpu)] = {
            "loops": res["loops"],
            "count": len(lost),
            "max_s": float(max(lost, default=0.0)),
        }
        every += res["stalls"]
        loops += res["loops"]
    union = merge(np.array(every))
    span = union[:, 1] - union[:, 0] if len(union) else np.zeros(0)
    write_json(
        out / FILE,
        {
            "period_s": period,
            "threshold_s": threshold,
            "loops": loops,
            "sched_fifo": rt,
            "cpus": cpus,
            "per_cpu": per_cpu,
            "stalls": union.tolist(),
            "count": int(len(union)),
            "total_s": float(span.sum()),
            "max_s": float(span.max(initial=0.0)),
        },
    )
    log(
        "stallmon",
        f"done: {len(cpus)} CPUs, {loops} loops, {len(union)} stalls over {1e3 * threshold:.0f} ms",
    )
    return 0


def load(path: Path) -> dict | None:
    """A run folder's stalls.json, or None if the monitor did not run."""
    p = path / FILE if path.is_dir() else path
    if not p.exists():
        return None
    d = json.loads(p.read_text())
    d.setdefault("source", "stall monitor")
    return d


def from_shaper_log(path: Path, t0_wall: float, slack: float = 0.001) -> dict:
    """The shaper's own timing record (shaper_delays.csv) as the witness, where no
    monitor can see the stalls (in the UML guest the host deschedules one guest
    process at a time, which a guest-side monitor does not see: docs/vcan.md).

    Frame i's stall is [due, sent]: from the instant its requested delay fell due to
    the instant the shaper sent it, if that is more than THRESHOLD_S.  The shaper
    logged these on its own clock; `explain` then still rejects a requested delay
    out of bounds, or a send the candump log dates later than the shaper says.
    t0_wall is scene time 0 on the log's wall clock (buslog.BusLog.t0)."""
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if rows.size == 0:
        iv = np.zeros((0, 2))
    else:
        base = t0_wall + rows[:, 1]
        iv = np.column_stack([base + rows[:, 2], base + rows[:, 3]])
        iv = iv[iv[:, 1] - iv[:, 0] > THRESHOLD_S]
    lost = iv[:, 1] - iv[:, 0]
    return {
        "source": "shaper's own record",
        "period_s": slack,
        "stalls": iv.tolist(),
        "count": int(len(iv)),
        "total_s": float(lost.sum()),
        "max_s": float(lost.max(initial=0.0)),
    }


def stall_time(stalls: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Stall time (s) measured inside each window [a_i, b_i]; stalls has shape (n, 2)."""
    s = merge(stalls)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if s.size == 0:
        return np.zeros(a.shape)
    lo = np.maximum(a[:, None], s[None, :, 0])
    hi = np.minimum(b[:, None], s[None, :, 1])
    return np.clip(hi - lo, 0.0, None).sum(axis=1)


def explain(
    sample_t: np.ndarray,
    deliver_t: np.ndarray,
    tau_M: float,
    stalls: np.ndarray,
    period: float,
) -> np.ndarray:
    """Which deliveries later than tau_M the measured stalls account for.

    Frame i, sampled at sample_t and delivered at deliver_t (wall s), was due by
    sample_t + tau_M at the latest; it is explained when the stall time measured
    in [sample_t + tau_M, deliver_t], plus the witness's resolution `period`,
    covers that whole late interval.  A stall that ended before the frame fell
    due explains nothing.  Returns a bool array; False for frames not late."""
    a, b = np.asarray(sample_t, dtype=float), np.asarray(deliver_t, dtype=float)
    excess = (b - a) - tau_M
    st = stall_time(stalls, a + tau_M, b)
    return (excess > 0) & (st > 0) & (st + period >= excess)
