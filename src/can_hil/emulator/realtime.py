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
from pathlib import Path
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


def leave_realtime() -> None:
    """Back to the normal scheduler once a node's real-time loop is over: its record
    writing must not hold a CPU at SCHED_FIFO priority while another node still runs
    its last steps (on a 2-CPU host the actuator ECU's writing starved the rig's last
    step for 100 ms).  The rig, whose steps end last, keeps its priority: the run
    waits for its records, and nothing judged runs after it."""
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass


now = time.monotonic


SPIN_S = float(os.environ.get("CAN_HIL_SPIN_S", "0.0002"))
# StepClock's CPU time per step costs two clock_gettime(CLOCK_THREAD_CPUTIME_ID) system
# calls a step (7 us each measured on a busy 2 GHz EPYC guest); CAN_HIL_CPU_TIME=0 skips
# them on a host where system calls are dearer (the CPU figures are then missing)
CPU_TIME = os.environ.get("CAN_HIL_CPU_TIME", "1").strip() != "0"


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


def timing_stats(
    late_s: np.ndarray | list[float], cpu_s: np.ndarray | list[float], deadline_s: float
) -> dict[str, float | int]:
    """The figures of a node's timing record: lateness of its step starts (ms), deadline
    misses (late by more than deadline_s), and CPU time per step (us, thread CPU time;
    NaN entries, steps not measured, are left out)."""
    lat = np.asarray(late_s, dtype=float)
    cpu = np.asarray(cpu_s, dtype=float)
    cpu = cpu[np.isfinite(cpu)]
    if lat.size == 0:
        return {"steps": 0}
    d: dict[str, float | int] = {
        "steps": int(lat.size),
        "jitter_median_ms": float(np.median(lat) * 1e3),
        "jitter_p99_ms": float(np.percentile(lat, 99) * 1e3),
        "jitter_max_ms": float(lat.max() * 1e3),
        "deadline_misses": int(np.sum(lat > deadline_s)),
        "deadline_s": deadline_s,
    }
    if cpu.size:
        d.update(
            {
                "cpu_median_us": float(np.median(cpu) * 1e6),
                "cpu_p99_us": float(np.percentile(cpu, 99) * 1e6),
                "cpu_max_us": float(cpu.max() * 1e6),
            }
        )
    return d


TIMING_FILE = "timing-{role}-{pid}.npz"


def save_timing(
    out: Path,
    role: str,
    late_s: np.ndarray | list[float],
    cpu_s: np.ndarray | list[float],
    period_s: float,
    what: str = "step start",
) -> Path:
    """A node's timing record beside its other files: out/timing-<role>-<pid>.npz.

    late_s: lateness (s) of each step start (or, `what`, of each send) against its
    due time on CLOCK_MONOTONIC; cpu_s: this thread's CPU time (s) per step (NaN:
    not measured); period_s: the node's step.  emulator/verdict.py judges these."""
    from can_hil.emulator.node import writing

    p = out / TIMING_FILE.format(role=role, pid=os.getpid())
    tmp = p.with_name(p.name + ".tmp.npz")  # a reader never sees half a file
    with writing(p):
        np.savez(
            tmp,
            role=np.array(role),
            what=np.array(what),
            period_s=np.array(float(period_s)),
            late_s=np.asarray(late_s, dtype=np.float32),
            cpu_s=np.asarray(cpu_s, dtype=np.float32),
        )
    os.replace(tmp, p)
    return p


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
    controller keep their exact step time); each step's lateness is logged,
    and the thread CPU time (time.thread_time) from its start to the next
    wait(): the step's own work, without the sleep.
    """

    def __init__(self, t0: float, dt: float, max_log: int = 2_000_000, clock: Any = None) -> None:
        self.t0, self.dt = t0, dt
        self.clock = REAL if clock is None else clock
        self.k = 0
        self.woke = t0
        self.late = np.zeros(min(max_log, 1 << 16))
        self.cpu = np.full(self.late.size, np.nan)
        self.n = 0
        self.max_log = max_log
        self._cpu0: float | None = None  # thread CPU time (s) when the logged step began

    def due(self, k: int) -> float:
        return self.t0 + k * self.dt

    def wait(self) -> int:
        """Block until step self.k is due; record its lateness (s) and the previous
        step's CPU time (s); return k and advance."""
        if self._cpu0 is not None:
            self.cpu[self.n - 1] = time.thread_time() - self._cpu0
            self._cpu0 = None
        d = self.due(self.k)
        self.woke = sleep_until(d) if self.clock is REAL else self.clock.sleep_until(d)
        late = self.woke - d
        if self.n >= self.late.size and self.late.size < self.max_log:
            size = min(self.late.size * 2, self.max_log)
            self.late = np.resize(self.late, size)
            self.cpu = np.concatenate([self.cpu, np.full(size - self.cpu.size, np.nan)])
        if self.n < self.late.size:
            self.late[self.n] = late
            self.n += 1
            if CPU_TIME:
                self._cpu0 = time.thread_time()
        k = self.k
        self.k += 1
        return k

    def stats(self, deadline_s: float | None = None) -> dict[str, float | int]:
        """Lateness of step starts (ms), deadline misses (late by more than one step)
        and CPU time per step (us; the last step's is not measured)."""
        lim = self.dt if deadline_s is None else deadline_s
        return timing_stats(self.late[: self.n], self.cpu[: self.n], lim)

    def save(self, out: Path, role: str) -> Path:
        """This clock's record as out/timing-<role>-<pid>.npz (save_timing)."""
        return save_timing(out, role, self.late[: self.n], self.cpu[: self.n], self.dt)
