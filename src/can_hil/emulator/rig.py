"""The rig: quarter car, road and actuator fault integrated in real time.

It runs the plant at the scenario's fixed step (1 kHz by default) on the
run's time base, half a step after the controller's step so it applies the
command of the same step (ZOH over the step, as in the offline simulator),
and publishes the sensor readings and the actuator's measured force through
the rig I/O block.  A command older than STALE_STEPS is not applied: the
actuator's power stage has its own watchdog and drops to zero force.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from can_hil.can import frames as fr
from can_hil.can.bus import open_bus
from can_hil.emulator.node import (
    RunStopped,
    log,
    ready,
    run_control,
    wait_for_start,
    write_json,
    writing,
)
from can_hil.emulator.realtime import StepClock, clock, try_realtime
from can_hil.emulator.rigio import RigIO
from can_hil.model.plant import discretize_plant, normalized_tyre_load
from can_hil.model.scenario import Scenario

STALE_STEPS = 10


def run_rig(sc: Scenario, shm: str, out: Path, announce: bool = True) -> int:
    dt = sc.step_s
    plant = discretize_plant(sc.plant, dt)
    t, rho, w = sc.exogenous(dt)
    n = rho.size
    road_term = plant.road_input(w)
    X = np.zeros((n + 1, 4))
    U = np.zeros(n)
    late_cmd = 0
    prev_cmd = 0  # steps that applied an older command than the step's own
    io = RigIO(shm)
    io.write_plant(-1, -dt, 0.0, 0.0, 0.0, 0.0, float(rho[0]))
    clk = clock("rig")
    with clk.bus(open_bus()) as bus:
        if announce:
            ready("rig")
        t0, run_id = wait_for_start(bus, clock=clk)
        steps = StepClock(t0 + 0.5 * dt, dt, clock=clk)
        rt_sched = not clk.virtual and try_realtime("rig")
        x = X[0]
        stopped = False
        for k in range(n):
            steps.wait()
            kc, u, _ = io.read_command()
            if kc < k - STALE_STEPS:
                u, late_cmd = 0.0, late_cmd + 1
            elif kc != k and k > 0:
                prev_cmd += 1
            uf = rho[k] * u
            accel = float(plant.C1[0] @ x + plant.D1[0] * uf)
            io.write_plant(k, k * dt, accel, float(x[0]), u, uf, float(rho[k]))
            U[k] = u
            x = plant.Phi @ x + plant.Gu * uf + road_term[k]
            X[k + 1] = x
            if k % 100 == 0:  # the bench may abort the run
                while (msg := bus.recv(timeout=0)) is not None:
                    if run_control(fr.decode(msg)) in (fr.RunState.STOP, fr.RunState.ABORT):
                        stopped = True
                if stopped:
                    n = k + 1
                    break
    io.close()
    steps.save(out, "rig")
    uf = rho[:n] * U[:n]
    accel = plant.C1[0] @ X[:n].T + plant.D1[0] * uf
    with writing(out / "rig.npz"):
        np.savez_compressed(
            out / "rig.npz",
            t=t[:n],
            x=X[: n + 1],
            u=U[:n],
            uf=uf,
            rho=rho[:n],
            accel=accel,
            deflection=X[:n, 0],
            tyre_load=normalized_tyre_load(X[:n], sc.plant),
            zr=np.asarray(sc.road.zr(t[:n])),
        )
    write_json(
        out / "rig.json",
        {
            "run_id": run_id,
            "steps": n,
            "stale_commands": late_cmd,
            "older_command_steps": prev_cmd,
            "timing": steps.stats(),
            "sched_fifo": rt_sched,
            "stopped_early": stopped,
        },
    )
    log("rig", f"done: {n} steps, {late_cmd} stale commands")
    return 0


def main_rig(sc: Scenario, shm: str, out: Path) -> int:
    try:
        return run_rig(sc, shm, out)
    except RunStopped:
        return 0
