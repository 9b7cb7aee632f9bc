"""Sensor ECU: samples y every h, runs the event trigger, sends released samples.

Sample i is taken at scene time i h: the ECU waits for the rig's plant step
i h / dt (its ADC is synchronised to the rig) and reads (accel, deflection).
Released samples go out as SensorSample frames (E2E counter +1 per frame);
a SensorAlive heartbeat every ALIVE_PERIOD_S lets the actuator tell a quiet
trigger from a dead sensor.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import can
import numpy as np

from can_hil.can import frames as fr
from can_hil.can import secoc, secured, sequence
from can_hil.can.bus import open_bus
from can_hil.control.controller import Controller
from can_hil.control.trigger import EventTrigger
from can_hil.emulator.node import RunStopped, log, ready, run_control, wait_for_start, write_json
from can_hil.emulator.realtime import (
    clock,
    leave_realtime,
    save_timing,
    timing_stats,
    try_realtime,
)
from can_hil.emulator.rigio import attach_rig
from can_hil.model.scenario import Scenario

ALIVE_PERIOD_S = 0.1


def run_sensor(
    sc: Scenario, ctrl: Controller, shm: str, out: Path, corner: str | None = None
) -> int:
    role = "sensor" if corner is None else f"sensor-{corner}"
    h = ctrl.network.h
    sps = round(h / sc.step_s)
    n_samples = int(np.ceil(sc.duration_s / h - 1e-9))
    trig = EventTrigger(ctrl.trigger.eps, ctrl.trigger.Omega)
    e2e_sample, e2e_alive = sequence.AliveCounter(), sequence.AliveCounter()
    io = attach_rig(shm, corner=corner)
    released: list[int] = []
    late = []
    woke_late: list[float] = []  # s: wake-up lateness of each sample's start
    cpu: list[float] = []  # s: thread CPU time of each sample's work
    off_step = 0
    last_seq: int | None = None
    alive_every = max(1, round(ALIVE_PERIOD_S / h))
    sender = None
    if secured.enabled():  # SecOC: every data-path frame authenticated, in CAN FD
        sender = secoc.Sender(
            secoc.load_key(), counter=secoc.FreshnessCounter(out / "secoc-sensor-fv")
        )

    def tx(m: can.Message) -> can.Message:
        return m if sender is None else secured.secure(m, sender)

    clk = clock(role)
    now, sleep_until = clk.now, clk.sleep_until
    with clk.bus(open_bus()) as bus:
        ready(role)
        t0, run_id = wait_for_start(bus, clock=clk)
        if sender is not None:  # lets the actuator's receiver (re)synchronise
            bus.send(secured.sync_frame(sender))
        if not clk.virtual:
            try_realtime("sensor")
        stopped = False
        i0 = max(0, int(np.ceil((now() - t0) / h)))  # > 0 when joining a run under way
        if i0:
            log(role, f"joining run {run_id} at sample {i0}")
        for i in range(i0, n_samples):
            due = t0 + i * h
            woke_late.append(sleep_until(due) - due)
            # the rig publishes step i*sps half a step after `due`: one wake-up there, not
            # polls from `due` on (they were most of a full-car sensor ECU's CPU time)
            sleep_until(due + 0.5 * sc.step_s)
            c0 = time.thread_time()
            # wait for the rig's step i*sps (it runs half a step after the due time)
            deadline = due + 5 * sc.step_s
            while (p := io.read_plant()).k < i * sps and now() < deadline:
                clk.sleep(0.0001)
            late.append(now() - due)
            if p.k != i * sps:
                off_step += 1  # the rig was late or ahead: this is not exactly y(i h)
            y = np.array([p.accel, p.defl])
            if trig.check(y):
                bus.send(
                    tx(
                        fr.encode_sensor_sample(
                            i, y[0], y[1], e2e_sample.next(), clip=True, corner=corner
                        )
                    )
                )
                released.append(i)
                last_seq = i
            if i % alive_every == 0:
                hb = fr.encode_sensor_alive(
                    e2e_alive.next(), i, last_seq, len(released), corner=corner
                )
                bus.send(tx(hb))
                if sender is not None and i % (10 * alive_every) == 0:
                    bus.send(secured.sync_frame(sender))  # a restarted receiver resyncs
            while (msg := bus.recv(timeout=0)) is not None:
                if run_control(fr.decode(msg)) in (fr.RunState.STOP, fr.RunState.ABORT):
                    stopped = True
            if stopped:
                break
            if i % 50 == 0:
                tm = (woke_late, cpu, sc.step_s, h)
                _report(out, run_id, trig, released, late, stopped, off_step, corner, tm)
            cpu.append(time.thread_time() - c0)
        if trig.sampled:  # a last heartbeat: the bus log then tells how many were sampled
            bus.send(
                tx(
                    fr.encode_sensor_alive(
                        e2e_alive.next(),
                        i,
                        last_seq,
                        len(released),
                        fr.SensorState.STOPPING,
                        corner=corner,
                    )
                )
            )
    leave_realtime()
    io.close()
    tm = (woke_late, cpu, sc.step_s, h)
    _report(out, run_id, trig, released, late, stopped, off_step, corner, tm, final=True)
    log(role, f"done: {trig.released} of {trig.sampled} samples released")
    return 0


def _report(
    out: Path,
    run_id: int,
    trig: EventTrigger,
    released: list[int],
    late: list[float],
    stopped: bool,
    off_step: int,
    corner: str | None = None,
    timing: tuple[list[float], list[float], float, float] | None = None,
    final: bool = False,
) -> None:
    """sensor-<pid>.json (a corner's: sensor-<corner>-<pid>.json) and its timing record
    (timing-sensor[-<corner>]-<pid>.npz), rewritten every second: a killed ECU leaves its
    counts behind.  timing: (wake-up lateness of each sample's start (s), CPU time of
    each sample's work (s), the deadline (s): the rig's step, a later wake-up reads a
    later plant step; the sampling period h, s); its figures go in the json of the final
    report only (they cost CPU time in the loop)."""
    lat = np.array(late)
    extra = {}
    if timing is not None:
        woke, cpu, deadline, period = timing
        if final:
            extra["timing"] = timing_stats(np.array(woke), np.array(cpu), deadline)
        save_timing(out, "sensor" if corner is None else f"sensor-{corner}", woke, cpu, period)
    tag = "" if corner is None else f"{corner}-"
    write_json(
        out / f"sensor-{tag}{os.getpid()}.json",
        {
            "run_id": run_id,
            "corner": corner,
            "sampled": trig.sampled,
            "released": trig.released,
            "released_seq": released,
            "sample_lateness_ms": {
                "median": float(np.median(lat) * 1e3) if lat.size else None,
                "p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
                "max": float(lat.max() * 1e3) if lat.size else None,
            },
            "stopped_early": stopped,
            "samples_not_at_their_step": off_step,
            **extra,
        },
    )


def main_sensor(
    sc: Scenario, ctrl: Controller, shm: str, out: Path, corner: str | None = None
) -> int:
    try:
        return run_sensor(sc, ctrl, shm, out, corner)
    except RunStopped:
        return 0
