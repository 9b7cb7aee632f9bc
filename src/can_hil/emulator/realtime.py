"""Fixed-step real-time scheduling on CLOCK_MONOTONIC, with its own timing statistics.

All processes of a run share CLOCK_MONOTONIC (one machine), so the run's
time base is a single number t0: step k of period dt is due at t0 + k dt.

Every node loop reads time through a Clock (`clock()`): RealClock is
CLOCK_MONOTONIC as above; with `can-hil run --clock virtual` the orchestrator
gives each node a channel to its clock master and `clock()` returns the
lock-step virtual clock instead (emulator/vclock.py).
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

# The shaper's deadlines are the tightest (a late send is a delay out of bounds), so it
# preempts the rest; the stall monitor, the witness of the shaper's stalls, is above it.
# The rig and the two ECUs share the rig I/O seqlock: one priority for the three, so on
# one CPU none preempts another inside a write (no inversion).
RT_PRIORITY = {"stallmon": 80, "shaper": 70, "rig": 50, "sensor": 50, "actuator": 50}


def try_realtime(role: str, priority: int | None = None) -> bool:
    """SCHED_FIFO for this process when permitted (root) and allowed by CAN_HIL_RT:
    "1" (default) every node, "0" none, or a comma-separated list of roles.

    The fixed-step loops sleep between steps, so they cannot starve the machine."""
    allowed = os.environ.get("CAN_HIL_RT", "1").strip()
    if allowed == "0" or (allowed != "1" and role not in allowed.split(",")):
        return False
    try:
        prio = RT_PRIORITY.get(role, 50) if priority is None else priority
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        return True
    except (PermissionError, OSError, AttributeError):
        return False


now = time.monotonic


SPIN_S = float(os.environ.get("CAN_HIL_SPIN_S", "0.0002"))


def sleep_until(deadline: float, spin_s: float | None = None) -> float:
    """Sleep until `deadline` (monotonic s), spinning the last `spin_s` for precision.

    Returns the time it woke.  With spin_s = 0 (CAN_HIL_SPIN_S=0) it costs one
    clock read and one sleep: the cheapest loop on hosts where syscalls are dear.
    """
    spin = SPIN_S if spin_s is None else spin_s
    t = now()
    while t < deadline:
        left = deadline - t
        if left > spin:
            time.sleep(left - spin)
        elif spin == 0:
            break
        t = now()
    return t


class RealClock:
    """Real time: CLOCK_MONOTONIC, sleeping with sleep_until, the bus as it is."""

    virtual = False
    name = "real-time"

    def now(self) -> float:
        return now()

    def sleep_until(self, deadline: float) -> float:
        return sleep_until(deadline)

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def bus(self, bus: Any, own: bool = False, frame_wake: bool = True) -> Any:
        """The bus a node uses: the bus itself in real time (own, frame_wake: for the
        virtual clock, emulator/vclock.py VirtualClock.bus)."""
        return bus

    def rx(self, msg: Any) -> float:
        """A received frame's reception time on this clock (s)."""
        from can_hil.emulator.node import rx_monotonic

        return rx_monotonic(msg)

    def wall_offset(self) -> float:
        """Receive timestamp minus this clock (s): frames carry wall-clock stamps."""
        from can_hil.emulator.node import wall_minus_monotonic

        return wall_minus_monotonic()[0]

    def command(self) -> str | None:
        """A command the clock master sent with a wake-up (virtual time only)."""
        return None


REAL = RealClock()
_CLOCK: Any = None


def clock(role: str = "") -> Any:
    """This process's clock: the virtual clock when started by `can-hil run --clock virtual`
    (CAN_HIL_CLOCK_FD, the channel to the clock master), else real time."""
    global _CLOCK
    if _CLOCK is None:
        fd = os.environ.get("CAN_HIL_CLOCK_FD")
        if fd:
            from can_hil.emulator.vclock import VirtualClock

            _CLOCK = VirtualClock(int(fd), role)
        else:
            _CLOCK = REAL
    return _CLOCK


class StepClock:
    """Step k is due at t0 + k dt.  wait() returns the step to run now.

    A late process runs every step it missed, in order (the plant and the
    controller keep their exact step time); each step's lateness is logged.
    """

    def __init__(self, t0: float, dt: float, max_log: int = 2_000_000, clock: Any = None) -> None:
        self.t0, self.dt = t0, dt
        self.clock = REAL if clock is None else clock
        self.k = 0
        self.woke = t0
        self.late = np.zeros(min(max_log, 1 << 16))
        self.n = 0
        self.max_log = max_log

    def due(self, k: int) -> float:
        return self.t0 + k * self.dt

    def wait(self) -> int:
        """Block until step self.k is due; record its lateness (s); return k and advance."""
        d = self.due(self.k)
        self.woke = sleep_until(d) if self.clock is REAL else self.clock.sleep_until(d)
        late = self.woke - d
        if self.n >= self.late.size and self.late.size < self.max_log:
            self.late = np.resize(self.late, min(self.late.size * 2, self.max_log))
        if self.n < self.late.size:
            self.late[self.n] = late
            self.n += 1
        k = self.k
        self.k += 1
        return k

    def stats(self, deadline_s: float | None = None) -> dict[str, float | int]:
        """Lateness of step starts (ms) and deadline misses (late by more than one step)."""
        lat = self.late[: self.n]
        lim = self.dt if deadline_s is None else deadline_s
        if lat.size == 0:
            return {"steps": 0}
        return {
            "steps": int(lat.size),
            "jitter_median_ms": float(np.median(lat) * 1e3),
            "jitter_p99_ms": float(np.percentile(lat, 99) * 1e3),
            "jitter_max_ms": float(lat.max() * 1e3),
            "deadline_misses": int(np.sum(lat > lim)),
            "deadline_s": lim,
        }
