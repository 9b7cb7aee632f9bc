"""The rig as a car: the 7-DOF full vehicle (model/vehicle.py) integrated in real time.

The same plant, roads, actuator and per-corner faults the offline full-car
simulator (sim/vehicle.py) uses, stepped in the same order: at step k read
each corner's command (rig I/O group of the corner), apply the actuator (lag,
fault, saturation), publish each corner's y = [body vertical acceleration at
the corner (m/s^2), suspension deflection (m)] with the applied force, then
one RK4 step with the forces held (model/vehicle_kernel.py: the numbers of
model/vehicle.py's numpy step, in a few microseconds).  Like the quarter-car
rig (emulator/rig.py) it runs half a step after the controllers' step, and a corner's command older
than STALE_STEPS is not applied (the power stage's watchdog: zero force).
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
from can_hil.emulator.rig import STALE_STEPS
from can_hil.emulator.rigio import RigIO
from can_hil.model.scenario import Scenario
from can_hil.model.tracks import Tracks
from can_hil.model.vehicle import CORNERS, NQ, arrays
from can_hil.model.vehicle_kernel import VehicleKernel
from can_hil.model.vehicle_setup import VehicleSetup


def run_vehicle_rig(sc: Scenario, shm: str, out: Path) -> int:
    vs = sc.vehicle or VehicleSetup(model="full")
    p = vs.params
    P = arrays(p)
    dt = sc.step_s
    n = round(sc.duration_s / dt)
    t = np.arange(n + 1) * dt
    tr = Tracks(sc.road, vs.tracks, p.wheelbase, p.track_f, vs.coherence_kappa)
    zr_h, w_h = tr.wheels(np.arange(2 * n + 1) * (dt / 2))  # the grid and the RK4 midpoints
    rho = np.stack(
        [np.asarray(f(t[:-1]), dtype=float) for f in vs.fault_profiles(sc.fault_spec)], 1
    )
    kern = VehicleKernel(p, P, dt)  # actuator + 7-DOF RK4, compiled; its lag state from rest
    kern.warm()  # the compiled code loaded now, not in step 0
    ios = [RigIO(shm, corner=c) for c in CORNERS]
    s = np.zeros((n + 1, 2 * NQ))
    acc, cacc, ft = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 4))
    defl = np.zeros((n, 4))
    u, uf = np.zeros((n, 4)), np.zeros((n, 4))
    late_cmd = np.zeros(4, dtype=int)
    for j, io in enumerate(ios):
        io.write_plant(-1, -dt, 0.0, 0.0, 0.0, 0.0, float(rho[0, j]))
    clk = clock("rig")
    with clk.bus(open_bus()) as bus:
        ready("rig")
        t0, run_id = wait_for_start(bus, clock=clk)
        steps = StepClock(t0 + 0.5 * dt, dt, clock=clk)
        rt_sched = not clk.virtual and try_realtime("rig")
        stopped = False
        for k in range(n):
            steps.wait()
            for j, io in enumerate(ios):
                kc, uj, _ = io.read_command()
                if kc < k - STALE_STEPS:
                    uj, late_cmd[j] = 0.0, late_cmd[j] + 1
                u[k, j] = uj
            kern.observe(k, s, u, rho, zr_h, w_h, uf, cacc, ft, acc, defl)
            for j, io in enumerate(ios):
                io.write_plant(k, k * dt, cacc[k, j], defl[k, j], u[k, j], uf[k, j], rho[k, j])
            kern.advance(k, s, uf, zr_h, w_h)
            if k % 100 == 0:  # the bench may abort the run
                while (msg := bus.recv(timeout=0)) is not None:
                    if run_control(fr.decode(msg)) in (fr.RunState.STOP, fr.RunState.ABORT):
                        stopped = True
                if stopped:
                    n = k + 1
                    break
    for io in ios:
        io.close()
    steps.save(out, "rig")
    zr = zr_h[0 : 2 * n : 2]
    with writing(out / "rig.npz"):
        np.savez_compressed(
            out / "rig.npz",
            t=t[:n],
            s=s[: n + 1],
            acc=acc[:n],
            corner_acc=cacc[:n],
            deflection=s[:n, :3] @ P.T.T - s[:n, 3:NQ],
            tyre_force=ft[:n],
            tyre_load=P.kt * (s[:n, 3:NQ] - zr) / P.F0,
            u=u[:n],
            uf=uf[:n],
            rho=rho[:n],
            zr=zr,
        )
    write_json(
        out / "rig.json",
        {
            "run_id": run_id,
            "plant": "full vehicle (model/vehicle.py)",
            "steps": n,
            "stale_commands": dict(zip(CORNERS, map(int, late_cmd), strict=True)),
            "timing": steps.stats(),
            "sched_fifo": rt_sched,
            "stopped_early": stopped,
        },
    )
    log("rig", f"done: {n} full-vehicle steps, stale commands {late_cmd.tolist()}")
    return 0


def main_vehicle_rig(sc: Scenario, shm: str, out: Path) -> int:
    try:
        return run_vehicle_rig(sc, shm, out)
    except RunStopped:
        return 0
