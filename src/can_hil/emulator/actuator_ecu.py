"""Actuator ECU: event-driven ZOH + fixed-step retarded DOFC, collocated with the actuator.

Each step (1 kHz by default) it drains the bus, validates every frame
(DBC layout, DLC, E2E CRC and alive counter, sequence number, value range),
hands valid delivered samples to the controller runtime (numpy DofcRuntime
or the generated C step), measures rho = measured force / applied force
(held while |force| < RHO_MIN_FORCE_N), steps the controller and writes the
force command to the rig.

Supervision: the sensor's SensorAlive heartbeat (100 ms) proves it is alive
even while the trigger is quiet.  No valid heartbeat or sample for SILENCE_S
-> safe state (zero force, a passive suspension); RECOVER_ALIVES valid
heartbeats in a row -> back to control with a fresh controller state.

A sample is applied at the step its frame arrived in (from the frame's
receive timestamp), not at the step a late loop happens to be in: a loop
that overran its period catches up through its steps, and a frame that
arrived during step k's period must not be applied at an earlier step (nor
refused as from the future).  On time, both are the step being processed.

On the full vehicle the process runs one Loop per corner it serves (all four
by default, or one per process): each corner's frames, rig I/O group, gate,
supervision and runtime are its own; they share the bus, the clock and the step.

A heartbeat proves the data path too: it reports the last released sample
(LastSeq); while a reported sample is overdue (neither it nor a later one
received by its instant + tau_M + OVERDUE_MARGIN_S), heartbeats do not count
as life, so a starved or
broken data path (e.g. a flood on the bus, emulator/canbus_shaper.py) ends
in the safe state like a silent sensor, and recovers once samples arrive.
"""

from __future__ import annotations

import csv
from collections import Counter, deque
from pathlib import Path

import can
import numpy as np

from can_hil.can import frames as fr
from can_hil.can import secoc, secured, sequence
from can_hil.can.bus import open_bus
from can_hil.control.controller import Controller
from can_hil.emulator.node import (
    RunStopped,
    log,
    ready,
    run_control,
    wait_for_start,
    write_json,
    writing,
)
from can_hil.emulator.realtime import StepClock, clock, leave_realtime, try_realtime
from can_hil.emulator.rigio import attach_rig
from can_hil.firmware.runtime import make_runtime
from can_hil.model.scenario import Scenario

SILENCE_S = 0.25
RECOVER_ALIVES = 2
RHO_MIN_FORCE_N = 20.0
STATUS_PERIOD_S = 0.02
OVERDUE_MARGIN_S = 0.02  # host and bus jitter beyond tau_M before a sample counts as overdue


def arrival_step(ts: float, wall_off: float, t0: float, dt: float, k: int, k_now: int) -> int:
    """The step a frame received at wall-clock time ts (s; 0 = unknown) is applied in.

    A frame that arrived during step j's period [t0 + j dt, t0 + (j+1) dt) is read
    by an on-time loop at step j + 1; so j + 1, kept within [k, k_now] (the step
    being processed .. the step real time is in; an implausible stamp gives k)."""
    if not ts:
        return k
    j = int(np.floor((ts - wall_off - t0) / dt)) + 1
    return min(max(j, k), k_now)


class RhoMeter:
    """rho = measured force / applied force (1), from the rig's last plant step; held
    while |applied force| <= RHO_MIN_FORCE_N and clipped to [0, 1.5].  The offline replay
    (orchestrator.replay_offline) measures rho by this same rule."""

    def __init__(self, initial: float) -> None:
        self.value = initial

    def update(self, u_applied: float, uf_meas: float) -> float:
        if abs(u_applied) > RHO_MIN_FORCE_N:
            self.value = min(max(uf_meas / u_applied, 0.0), 1.5)
        return self.value


class SampleGate:
    """Every check a delivered frame must pass before it may reach the controller.

    Order: DBC layout, DLC, CRC and range (decode); sequence number against the
    local clock; then the E2E alive counter.  A frame whose counter jumps
    (WRONG_SEQUENCE) is rejected without becoming the reference, so one forged or
    corrupted frame does not also cost the next genuine one; RESYNC_AFTER such
    frames in a row are a restarted sender, and the reference follows it.  Up to
    MAX_DELTA - 1 lost frames are tolerated (the sequence number catches long gaps).
    """

    MAX_DELTA = 3
    RESYNC_AFTER = 3

    def __init__(self, sps: int, element: str = fr.SENSOR_SAMPLE) -> None:
        self.sps = sps
        self.e2e = sequence.E2EReceiver(element, max_delta=self.MAX_DELTA)
        self.last_seq: int | None = None
        self.rejects: Counter[str] = Counter()
        self.accepted = 0
        self._wrong_in_row = 0

    def check(self, d: fr.Decoded, k: int) -> tuple[int, np.ndarray] | str:
        """(seq, y) for a valid delivered sample at step k, else the reject reason."""
        if not d.ok:
            return d.error.value if d.error else "invalid"
        seq = sequence.unwrap_seq(int(d["Seq"]), k // self.sps)
        if self.last_seq is not None and seq <= self.last_seq:
            return "seq_repeated"
        if seq * self.sps > k:
            return "seq_from_future"
        ref = self.e2e.last
        cc = self.e2e.check_decoded(d)
        if cc.status == sequence.CounterStatus.WRONG_SEQUENCE:
            self._wrong_in_row += 1
            if self._wrong_in_row < self.RESYNC_AFTER:
                self.e2e.last = ref  # not a reference until it proves to be the sender
            return f"e2e_counter_{cc.status.value}"
        if not cc.accept:
            return f"e2e_counter_{cc.status.value}"
        self._wrong_in_row = 0
        self.last_seq = seq
        self.accepted += 1
        return seq, np.array([float(d["BodyAccel"]), float(d["SuspDefl"])])


class Loop:
    """One corner's control loop: its gate, heartbeat supervision, safe state, runtime.

    corner None is the quarter car (SensorSampleDelivered, SensorAlive, ActuatorStatus);
    a full-vehicle corner uses its own frames and rig I/O group.  An actuator ECU
    process runs one Loop, or four (one per corner) on one bus connection and clock."""

    def __init__(
        self, sc: Scenario, ctrl: Controller, shm: str, law: str, corner: str | None
    ) -> None:
        from can_hil.control.network import network_bounds

        dt = sc.step_s
        self.corner, self.n, self.dt = corner, round(sc.duration_s / dt), dt
        self.ids = {
            fr.frame_id(fr.corner_name(fr.SENSOR_SAMPLE_DELIVERED, corner)): "sample",
            fr.frame_id(fr.corner_name(fr.SENSOR_ALIVE, corner)): "alive",
        }
        self.rt = make_runtime(ctrl, dt, law)
        self.sps = round(ctrl.network.h / dt)
        self.gate = SampleGate(self.sps, fr.corner_name(fr.SENSOR_SAMPLE, corner))
        self.alive = sequence.E2EReceiver(fr.corner_name(fr.SENSOR_ALIVE, corner))
        self.io = attach_rig(shm, corner=corner)
        self.U, self.RHO = np.zeros(self.n), np.zeros(self.n)
        self.MODE = np.zeros(self.n, dtype=np.int8)
        self.accepted: list[tuple[int, int, float]] = []
        self.used: list[tuple[int, int, float, float, float]] = []  # valid samples: seq, k, t, y
        self.rejects_log: list[tuple[float, str, str, str]] = []
        self.events: list[tuple[float, str]] = []
        self.counter = sequence.AliveCounter()
        self.rho = RhoMeter(ctrl.rho_bounds[1])
        self.rho_meas = self.rho.value
        self.h, _, self.tau_M = network_bounds(sc, ctrl)
        self.reported: deque[int] = deque()  # heartbeats' LastSeq (unwrapped) not yet received
        self.overdue_alives = 0
        self.held: list[tuple[int, tuple[int, np.ndarray]]] = []  # (apply step, sample), in order
        self.good_alives = 0
        self.safe = False
        self.sample: tuple[int, np.ndarray] | None = None

    def start(self, t0: float) -> None:
        self.t0 = self.last_life = t0  # grace period: the sensor starts with the run

    def begin_step(self, k: int) -> None:
        self.sample = None
        while self.held and self.held[0][0] <= k:  # arrived in a period this late loop reaches
            self.sample = self.held.pop(0)[1]

    def reject(self, t: float, fid: int, why: str, detail: str = "") -> None:
        self.rejects_log.append((t - self.t0, f"0x{fid:X}", why, detail))

    def on_sample(self, d: fr.Decoded, fid: int, t: float, k: int, ka: int) -> None:
        r = self.gate.check(d, ka)
        if isinstance(r, str):
            self.gate.rejects[r] += 1
            self.reject(t, fid, r, d.detail)
            return
        if ka > k:
            self.held.append((ka, r))
        else:
            self.sample = r  # the newest valid sample wins (all are in order)
        self.used.append((r[0], ka, t - self.t0, float(r[1][0]), float(r[1][1])))
        self.last_life = t

    def on_alive(self, d: fr.Decoded, t: float, k: int) -> None:
        if not d.ok:
            self.gate.rejects[f"alive_{d.error.value if d.error else 'invalid'}"] += 1
            self.good_alives = 0
            return
        cc = self.alive.check_decoded(d)
        running = int(d["SensorState"]) == int(fr.SensorState.RUNNING)
        if cc.accept and int(d["LastSeqValid"]):
            q = sequence.unwrap_seq(int(d["LastSeq"]), k // self.sps)
            if not self.reported or q > self.reported[-1]:
                self.reported.append(q)
        last = self.gate.last_seq
        while self.reported and last is not None and self.reported[0] <= last:
            self.reported.popleft()  # received, or older than one received
        late = bool(self.reported) and (
            t - (self.t0 + self.reported[0] * self.h) > self.tau_M + OVERDUE_MARGIN_S
        )
        self.overdue_alives += bool(cc.accept and running and late)
        if cc.accept and running and not late:
            self.last_life = t
            self.good_alives += 1
        else:
            self.good_alives = 0

    def end_step(self, k: int, t: float, bus: can.BusABC, status: bool) -> None:
        """Safe-state supervision, the controller step and the command to the rig."""
        name = "actuator" if self.corner is None else f"actuator-{self.corner}"
        # silence is judged on the scene's clock: the sensor stops with the scene, so time
        # a late loop spends past the scene's end (catching up after a stall) is not silence
        silent = min(t, self.t0 + self.n * self.dt) - self.last_life
        if not self.safe and silent > SILENCE_S:
            self.safe = True
            self.good_alives = 0
            self.rt.enter_safe()
            self.events.append((t - self.t0, "enter_safe"))
            log(name, f"sensor silent for {SILENCE_S * 1e3:.0f} ms: safe state")
        elif self.safe and self.good_alives >= RECOVER_ALIVES and silent <= SILENCE_S:
            self.safe = False
            self.rt.exit_safe()
            self.events.append((t - self.t0, "exit_safe"))
            log(name, "sensor alive again: control resumed")
        if self.sample is not None and not self.safe:
            self.rt.on_sample(*self.sample)
            self.accepted.append((self.sample[0], k, t - self.t0))
        p = self.io.read_plant()
        self.rho_meas = self.rho.update(p.u_applied, p.uf_meas)
        u = self.rt.step(self.rho_meas)
        self.io.write_command(k, u, int(self.safe))
        self.U[k], self.RHO[k], self.MODE[k] = u, self.rho_meas, int(self.safe)
        if status:
            mode = fr.ActuatorMode.SAFE if self.safe else fr.ActuatorMode.NORMAL
            bus.send(
                fr.encode_actuator_status(
                    self.counter.next(),
                    u,
                    p.uf_meas,
                    self.rho_meas,
                    mode,
                    clip=True,
                    corner=self.corner,
                )
            )

    def write(self, out: Path, n: int, common: dict) -> None:
        """actuator.npz/.json and actuator_rejects.csv (a corner's: actuator-<c>.*)."""
        tag = "" if self.corner is None else f"-{self.corner}"
        self.io.close()
        with writing(out / f"actuator{tag}.npz"):
            np.savez_compressed(
                out / f"actuator{tag}.npz",
                u=self.U[:n],
                rho_meas=self.RHO[:n],
                mode=self.MODE[:n],
                accepted=np.array(self.accepted, dtype=float).reshape(-1, 3),
                valid_samples=np.array(self.used, dtype=float).reshape(-1, 5),
            )
        with open(out / f"actuator_rejects{tag}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["scene_time_s", "id", "reason", "detail"])
            w.writerows(self.rejects_log)
        write_json(
            out / f"actuator{tag}.json",
            {
                **common,
                "corner": self.corner,
                "steps": n,
                "accepted_samples": self.gate.accepted,
                "rejected": dict(self.gate.rejects),
                "alive_counter": {
                    "ok": self.alive.n_ok,
                    "repeated": self.alive.n_repeated,
                    "wrong_sequence": self.alive.n_wrong_sequence,
                },
                "events": self.events,
                "alives_with_sample_overdue": self.overdue_alives,
                "missing_history": int(self.rt.missing_history),
            },
        )


def run_actuator(
    sc: Scenario,
    ctrl: Controller,
    shm: str,
    out: Path,
    law: str = "numpy",
    corners: tuple[str | None, ...] = (None,),
) -> int:
    """The actuator ECU: one Loop per entry of `corners` (None: the quarter car)."""
    dt = sc.step_s
    n = round(sc.duration_s / dt)
    loops = [Loop(sc, ctrl, shm, law, c) for c in corners]
    by_id = {fid: (lp, what) for lp in loops for fid, what in lp.ids.items()}
    role = "actuator" if len(corners) != 1 or corners[0] is None else f"actuator-{corners[0]}"
    status_every = max(1, round(STATUS_PERIOD_S / dt))
    inbox = secured.Inbox(secoc.Receiver(secoc.load_key())) if secured.enabled() else None
    unknown: Counter[str] = (
        Counter()
    )  # frames of no loop here (several loops: not one corner's business)
    clk = clock(role)
    with clk.bus(open_bus()) as bus:
        ready(role)
        t0, run_id = wait_for_start(bus, clock=clk)
        steps = StepClock(t0, dt, clock=clk)
        wall_off = clk.wall_offset()  # once: the receive timestamps are wall clock
        for lp in loops:
            lp.start(t0)
        rt_sched = not clk.virtual and try_realtime("actuator")
        stopped = False
        for k in range(n):
            steps.wait()
            t = steps.woke  # one clock read per step: syscalls are dear in some guests
            for lp in loops:
                lp.begin_step(k)
            k_now = max(k, int((t - t0) / dt))  # the step real time is in
            while (msg := bus.recv(timeout=0)) is not None:
                fid = msg.arbitration_id
                if inbox is None:
                    d = fr.decode(msg)
                else:  # SecOC: MAC and freshness first; a rejected frame goes no further
                    dd = inbox.accept(msg)
                    if dd is None:
                        if inbox.last_reason and fid != 0:  # not the flood
                            loops[0].reject(t, fid, inbox.last_reason)
                        continue
                    d = dd
                hit = by_id.get(fid)
                if hit is None and d.error == fr.ErrorKind.UNKNOWN_ID:
                    if len(loops) > 1:
                        unknown[f"0x{fid:X}"] += 1
                        continue
                    hit = (loops[0], "sample")  # the quarter car's gate counts it
                if hit is not None and hit[1] == "sample":
                    ka = arrival_step(msg.timestamp, wall_off, t0, dt, k, k_now)
                    hit[0].on_sample(d, fid, t, k, ka)
                elif hit is not None:
                    hit[0].on_alive(d, t, k)
                elif run_control(d) in (fr.RunState.STOP, fr.RunState.ABORT):
                    stopped = True
            for lp in loops:
                lp.end_step(k, t, bus, k % status_every == 0)
            if stopped:
                n = k + 1
                break
    leave_realtime()
    common = {
        "run_id": run_id,
        "law": law,
        "loops_in_process": len(loops),
        "unknown_ids": dict(unknown),
        "timing": steps.stats(),
        "sched_fifo": rt_sched,
        "stopped_early": stopped,
        "secoc": None
        if inbox is None
        else {"accepted": inbox.receiver.accepted, "rejected": dict(inbox.rejected)},
    }
    steps.save(out, role)
    for lp in loops:
        lp.write(out, n, common)
    log(
        role,
        "done: "
        + ", ".join(
            f"{lp.corner or 'quarter car'} {lp.gate.accepted} samples "
            f"used, rejected {dict(lp.gate.rejects)}"
            for lp in loops
        ),
    )
    return 0


def main_actuator(
    sc: Scenario,
    ctrl: Controller,
    shm: str,
    out: Path,
    law: str,
    corners: tuple[str | None, ...] = (None,),
) -> int:
    try:
        return run_actuator(sc, ctrl, shm, out, law, corners)
    except RunStopped:
        return 0
