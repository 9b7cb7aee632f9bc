"""Bus shaper: a gateway that delivers each released sample after a bounded delay.

Every valid SensorSample frame is re-emitted as SensorSampleDelivered, data
bytes verbatim (E2E stays end to end), at sample instant + tau, tau drawn by
the same BoundedDelay the offline simulator uses, in order.  Frames failing
the DBC or E2E checks, or whose Seq is implausible for the run's clock, are
dropped and counted.  The sample instant is t0 + seq h on the run's time
base (default), or the frame's reception time (`time_base="rx"`, for
saturation benchmarks without a run).  tau is drawn from
[tau_m + guard, tau_M - guard]: the guard absorbs this process's wake-up
jitter and the bus latency so the delivered delay stays in bounds.  Every
frame's requested and actual delay is logged.

On the full vehicle it serves the four corners' SensorSample<c> frames alike,
each corner with its own in-order BoundedDelay seeded as the offline full-car
simulator seeds that corner (model/vehicle.py corner_seeds), so the corners'
delays are drawn as offline; frames leave in due order across corners.
"""

from __future__ import annotations

import bisect
import csv
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

from can_hil.can import frames as fr
from can_hil.can import secured, sequence
from can_hil.can.bus import open_bus
from can_hil.control.delay import BoundedDelay
from can_hil.emulator.node import (
    RunStopped,
    log,
    ready,
    run_control,
    wait_for_start,
    write_json,
)
from can_hil.emulator.realtime import (
    clock,
    leave_realtime,
    save_timing,
    timing_stats,
    try_realtime,
)

# at import, before READY: imported at the first corner's frame it cost 30-50 ms and
# delivered every corner's first sample late
from can_hil.model.vehicle import CORNERS, corner_seeds

GUARD_S = float(os.environ.get("CAN_HIL_SHAPER_GUARD_S", "0.001"))
SEND_AHEAD_S = 0.0002  # wake this early and spin to the due time


class Shaper:
    """The shaping logic, independent of processes and buses (testable on its own).

    BoundedDelay's draws; emulator/canbus_shaper.py's subclass on the CAN bus model."""

    max_sleep = 0.05  # s: the longest wait for a frame when nothing is due

    def __init__(
        self,
        h: float,
        tau_m: float,
        tau_M: float,
        seed: int,
        t0: float,
        time_base: str = "seq",
        guard: float = GUARD_S,
        distribution: str = "uniform",
    ):
        g = min(guard, (tau_M - tau_m) / 4)
        self.delay = BoundedDelay(tau_m + g, tau_M - g, seed=seed, distribution=distribution)
        self.h, self.t0, self.time_base = h, t0, time_base
        self.tau_m, self.tau_M = tau_m, tau_M
        self.queue: deque[tuple[float, can.Message, int, float, float]] = deque()
        self.last_seq: int | None = None
        self._bounds = (tau_m + g, tau_M - g, seed, distribution)
        self._corner_delay: dict[str, BoundedDelay] = {}
        self._corner_last: dict[str, int | None] = {}
        self.log: list[tuple[int, float, float, float, float]] = []
        self.dropped: dict[str, int] = {}
        self.late_on_arrival = 0

    def offer(self, msg: can.Message, rx: float) -> None:
        """A frame seen on the bus at time rx (monotonic s)."""
        is_sample, corner = fr.corner_of_id(msg.arbitration_id, fr.SENSOR_SAMPLE)
        if not is_sample:
            return
        # The shaper schedules by the frame's Seq, so it must trust it: a corrupted frame
        # would otherwise set the in-order reference and hold every later sample back.
        # an authenticated (CAN FD) frame: read Seq from its classic part; no key needed
        d = fr.decode(secured.classic_view(msg) if msg.is_fd else msg)
        if d.error is not None:
            self._drop(d.error.value)
            self._reject(msg, rx)
            return
        if self.time_base == "seq":
            seq = sequence.unwrap_seq(int(d["Seq"]), max(0, round((rx - self.t0) / self.h)))
            # a sample is sent after it was taken, and well within a second of it
            if not -self.h <= rx - (self.t0 + seq * self.h) <= 1.0:
                self._drop("implausible_seq")
                self._reject(msg, rx)
                return
        else:
            last = self.last_seq if corner is None else self._corner_last.get(corner)
            seq = sequence.unwrap_seq(int(d["Seq"]), last)
        sent = self.t0 + seq * self.h if self.time_base == "seq" else rx
        fwd = secured.forward(msg) if msg.is_fd else fr.as_delivered(msg)  # bytes unchanged
        if corner is None:
            self.last_seq = seq
            self._enqueue(msg, fwd, seq, sent, rx)
        else:
            self._corner_last[corner] = seq
            self._enqueue_corner(corner, fwd, seq, sent, rx)

    def _enqueue_corner(self, corner: str, fwd: can.Message, seq: int, sent: float, rx: float):
        """A full-vehicle corner's sample: its own delay law, merged into the queue by due
        time (ties keep arrival order, so each corner stays in order)."""
        if corner not in self._corner_delay:
            lo, hi, seed, dist = self._bounds
            sd = corner_seeds(seed)[CORNERS.index(corner)]
            self._corner_delay[corner] = BoundedDelay(lo, hi, seed=sd, distribution=dist)
        due, tau = self._corner_delay[corner].schedule(sent)
        if due < rx:
            self.late_on_arrival += 1
            due = rx
        bisect.insort(self.queue, (due, fwd, seq, sent, tau), key=lambda e: e[0])

    def _enqueue(self, msg: can.Message, fwd: can.Message, seq: int, sent: float, rx: float):
        due, tau = self.delay.schedule(sent)
        if due < rx:
            self.late_on_arrival += 1
            due = rx
        self.queue.append((due, fwd, seq, sent, tau))

    def _reject(self, msg: can.Message, rx: float) -> None:
        """A sample frame refused (not forwarded): the bus model still carries it."""

    def observe(self, msg: can.Message, rx: float) -> None:
        """Any frame seen on the bus (the bus model puts it on its bus)."""

    def advance(self, now: float) -> None:
        """Let time pass to `now` (the bus model decides its arbitrations)."""

    def pending(self) -> bool:
        """Frames still to deliver (or, on the bus model, still to be transmitted)."""
        return bool(self.queue)

    def report(self, busy_span: float) -> dict:
        return {"law": "bounded", "distribution": self.delay.distribution}

    def _drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def next_due(self) -> float | None:
        return self.queue[0][0] if self.queue else None

    def pop_due(self, t: float) -> list[tuple[can.Message, int, float, float, float]]:
        out = []
        while self.queue and self.queue[0][0] <= t:
            due, m, seq, sent, tau = self.queue.popleft()
            out.append((m, seq, sent, tau, due))
        return out


def run_shaper(
    h: float,
    tau_m: float,
    tau_M: float,
    seed: int,
    out: Path | None,
    duration: float | None = None,
    time_base: str = "seq",
    distribution: str = "uniform",
    make: Callable[[float], Shaper] | None = None,
) -> int:
    """The shaper process.  `make(t0)` builds the shaper once the run's time base t0 (s,
    monotonic) is known (the caller picks the kind, e.g. the CAN bus model's); None: the
    uniform or distribution-drawn Shaper."""
    clk = clock("shaper")
    now, sleep_until = clk.now, clk.sleep_until
    with clk.bus(open_bus()) as bus:
        ready("shaper")
        if time_base == "seq":
            t0, run_id = wait_for_start(bus, clock=clk)
        else:
            t0, run_id = now(), 0
        rt_sched = not clk.virtual and try_realtime("shaper")
        sh: Shaper
        if make is None:
            sh = Shaper(h, tau_m, tau_M, seed, t0, time_base, distribution=distribution)
        else:
            sh = make(t0)
        rows: list[tuple[int, float, float, float, float, int]] = []
        end = None if duration is None else t0 + duration + tau_M + 0.5
        stopping = False
        cpu: list[float] = []  # s: thread CPU time of each loop iteration
        c_prev = time.thread_time()

        def take(msg: can.Message) -> bool:
            """Offer a received frame to the shaper; True for RunControl STOP or ABORT."""
            rx = clk.rx(msg)
            sh.observe(msg, rx)
            if msg.arbitration_id == fr.ID_RUN_CONTROL:
                return run_control(fr.decode(msg)) in (fr.RunState.STOP, fr.RunState.ABORT)
            sh.offer(msg, rx)
            return False

        while True:
            c = time.thread_time()
            cpu.append(c - c_prev)
            c_prev = c
            # 1. take in everything that has arrived (never starve reception under load)
            while (msg := bus.recv(timeout=0)) is not None:
                if take(msg):
                    stopping, end = True, now()
            # 2. deliver what is due
            t = now()
            sh.advance(t)
            for m, seq, sent, tau, d_ in sh.pop_due(t + SEND_AHEAD_S):
                sleep_until(d_)
                bus.send(m)
                rows.append((seq, sent - t0, tau, now() - sent, d_ - sent, _corner_index(m)))
            if (end is not None and now() > end or stopping) and not sh.pending():
                break
            # 3. sleep until the next due frame or the next arrival, whichever is first
            due = sh.next_due()
            timeout = sh.max_sleep if due is None else max(0.0, due - now() - SEND_AHEAD_S)
            timeout = min(timeout, sh.max_sleep)
            msg = bus.recv(timeout=timeout)
            if msg is not None and take(msg):
                stopping, end = True, now()
    leave_realtime()
    if out is not None:
        with open(out / "shaper_delays.csv", "w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(
                [
                    "seq",
                    "sample_time_s",
                    "requested_delay_s",
                    "actual_delay_s",
                    "scheduled_delay_s",
                    "corner",  # -1 the quarter car, 0..3 FL, FR, RL, RR
                ]
            )
            wr.writerows(rows)
        act = [r[3] for r in rows]
        late = [r[3] - r[4] for r in rows]  # s: each send after its due time
        save_timing(out, "shaper", late, cpu, float("nan"), what="send")
        write_json(
            out / "shaper.json",
            {
                "run_id": run_id,
                "forwarded": len(rows),
                "dropped": sh.dropped,
                "late_on_arrival": sh.late_on_arrival,
                "actual_delay_min_s": min(act) if act else None,
                "actual_delay_max_s": max(act) if act else None,
                "out_of_bounds": sum(1 for a in act if not tau_m <= a <= tau_M),
                # sent later than scheduled by more than the guard: the host stalled us
                "late_sends": sum(1 for r in rows if r[3] - r[4] > GUARD_S),
                "tau_m_s": tau_m,
                "tau_M_s": tau_M,
                "seed": seed,
                "sched_fifo": rt_sched,
                "guard_s": GUARD_S,
                # each send's lateness against its due time (a miss: later than the guard)
                # and the CPU time of each loop iteration
                "timing": timing_stats(np.array(late), np.array(cpu), GUARD_S),
                "delay_law": sh.report(max(0.0, now() - t0)),
            },
        )
    log("shaper", f"done: {len(rows)} frames forwarded")
    return 0


def _corner_index(m: can.Message) -> int:
    _, c = fr.corner_of_id(m.arbitration_id, fr.SENSOR_SAMPLE_DELIVERED)
    return -1 if c is None else fr.CORNERS.index(c)


def main_shaper(*args, **kw) -> int:
    try:
        return run_shaper(*args, **kw)
    except RunStopped:
        return 0
