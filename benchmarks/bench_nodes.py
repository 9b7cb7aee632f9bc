"""CPU per step of each emulator node's work, the numpy step math against the compiled one.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_nodes.py [--steps N]

First the step math alone: the 7-DOF step (actuator, outputs, RK4) and one
corner's controller step.  Then each node's per-step work, as its loop does it,
without the loop's sleeping or the socket (a stub bus whose send() does nothing;
frames are still encoded):

* rig, full car: read the four corners' commands from the rig I/O block, the
  actuator and the 7-DOF plant's outputs, publish the four corners' y, one RK4
  step (emulator/vehicle_rig.py);
* actuator ECU, four corners: begin_step and end_step of the four Loops
  (supervision, rig I/O read, controller step, command write, the status frame
  every 20 ms encoded), plus one delivered sample per corner every h, decoded and
  gated (emulator/actuator_ecu.py);
* sensor ECU, one corner, per sample (every h): rig I/O read, event trigger, the
  frame encoded, the heartbeat every 100 ms (emulator/sensor_ecu.py);
* shaper, per frame: Shaper.offer (decode, Seq check, delay draw, queue) and
  pop_due (emulator/shaper.py);
* quarter car: the rig's step (emulator/rig.py) and the one-corner actuator step.

"before" is the numpy step math the loops ran before the compiled kernels, kept
callable: model/vehicle.py Actuator.apply, derivative and rk4_step (the rig) and
DofcRuntime.step_blend (the controller; sim/vehicle.py's compiled=False is the same
path, and reproduces the earlier simulator bit for bit).  "after" is what the
loops call now: model/vehicle_kernel.py VehicleKernel and DofcRuntime.step.  The
sensor, the shaper and the quarter-car rig have no compiled path: one number each.
CPU time is time.process_time of this process, best of --repeat blocks of --steps
steps, in microseconds per step.  The headroom adds the nodes' CPU per 1 ms of
scene (sensors and shaper at their rates: four corners, one sample per h, every
sample released, the event trigger's worst case) and compares it with the 2000 us
of CPU two cores have per millisecond; the stall monitor and the loops' own
sleeping and bus reads are not in it.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from multiprocessing import resource_tracker
from pathlib import Path

import numpy as np

from can_hil.can import frames as fr
from can_hil.control import controller as ctl
from can_hil.control.trigger import EventTrigger
from can_hil.emulator.actuator_ecu import Loop
from can_hil.emulator.rigio import RigIO
from can_hil.emulator.shaper import Shaper
from can_hil.model import scenario as scn
from can_hil.model.plant import discretize_plant
from can_hil.model.tracks import Tracks
from can_hil.model.vehicle import CORNERS, NQ, Actuator, arrays, derivative, rk4_step
from can_hil.model.vehicle_kernel import VehicleKernel
from can_hil.sim.simulate import network_bounds

ROOT = Path(__file__).resolve().parents[1]


class StubBus:
    """send() does nothing: the socket's cost is not the node's step math."""

    def send(self, msg) -> None:
        pass


def best_us(run: Callable[[int], None], steps: int, repeat: int) -> float:
    """Best of `repeat` blocks: CPU microseconds per step of run(k) over `steps` steps."""
    best = float("inf")
    for _ in range(repeat):
        c0 = time.process_time()
        for k in range(steps):
            run(k)
        best = min(best, (time.process_time() - c0) / steps * 1e6)
    return best


def rig_full(sc, shm: str, n: int, compiled: bool) -> Callable[[int], None]:
    """One step of emulator/vehicle_rig.py's loop body (numpy or compiled math)."""
    vs = sc.vehicle
    p = vs.params
    P = arrays(p)
    dt = sc.step_s
    tr = Tracks(sc.road, vs.tracks, p.wheelbase, p.track_f, vs.coherence_kappa)
    zr_h, w_h = tr.wheels(np.arange(2 * n + 1) * (dt / 2))
    t = np.arange(n) * dt
    rho = np.stack([np.asarray(f(t), dtype=float) for f in vs.fault_profiles(sc.fault_spec)], 1)
    ios = [RigIO(shm, corner=c) for c in CORNERS]
    s = np.zeros((n + 1, 2 * NQ))
    acc, cacc, ft, defl = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    u, uf = np.zeros((n, 4)), np.zeros((n, 4))
    act = Actuator(p, dt)
    kern = VehicleKernel(p, P, dt)
    kern.warm()

    def read(k: int) -> None:
        for j, io in enumerate(ios):
            _, uj, _ = io.read_command()
            u[k, j] = uj + 500.0 * np.sin(0.01 * k + j)  # a moving command

    def step_numpy(k: int) -> None:
        k %= n
        read(k)
        uf[k] = act.apply(u[k], rho[k])
        r0 = (zr_h[2 * k], w_h[2 * k])
        k1, cacc[k], ft[k] = derivative(P, s[k], uf[k], *r0)
        acc[k] = k1[NQ : NQ + 3]
        d = P.T @ s[k, :3] - s[k, 3:NQ]
        for j, io in enumerate(ios):
            io.write_plant(k, k * dt, cacc[k, j], d[j], u[k, j], uf[k, j], rho[k, j])
        rm, r1 = (zr_h[2 * k + 1], w_h[2 * k + 1]), (zr_h[2 * k + 2], w_h[2 * k + 2])
        s[k + 1] = rk4_step(P, s[k], uf[k], dt, r0, rm, r1, k1=k1)

    def step_compiled(k: int) -> None:
        k %= n
        read(k)
        kern.observe(k, s, u, rho, zr_h, w_h, uf, cacc, ft, acc, defl)
        for j, io in enumerate(ios):
            io.write_plant(k, k * dt, cacc[k, j], defl[k, j], u[k, j], uf[k, j], rho[k, j])
        kern.advance(k, s, uf, zr_h, w_h)

    return step_compiled if compiled else step_numpy


def plant_math(sc, n: int, compiled: bool) -> Callable[[int], None]:
    """The 7-DOF step alone (actuator, outputs, RK4), no rig I/O."""
    vs = sc.vehicle
    p = vs.params
    P = arrays(p)
    dt = sc.step_s
    tr = Tracks(sc.road, vs.tracks, p.wheelbase, p.track_f, vs.coherence_kappa)
    zr_h, w_h = tr.wheels(np.arange(2 * n + 1) * (dt / 2))
    s = np.zeros((n + 1, 2 * NQ))
    acc, cacc, ft, defl = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    u = 500.0 * np.sin(0.01 * np.arange(n)[:, None] + np.arange(4))
    rho, uf = np.full((n, 4), 0.8), np.zeros((n, 4))
    act = Actuator(p, dt)
    kern = VehicleKernel(p, P, dt)
    kern.warm()

    def step_numpy(k: int) -> None:
        k %= n
        uf[k] = act.apply(u[k], rho[k])
        r0 = (zr_h[2 * k], w_h[2 * k])
        k1, cacc[k], ft[k] = derivative(P, s[k], uf[k], *r0)
        acc[k] = k1[NQ : NQ + 3]
        defl[k] = P.T @ s[k, :3] - s[k, 3:NQ]
        rm, r1 = (zr_h[2 * k + 1], w_h[2 * k + 1]), (zr_h[2 * k + 2], w_h[2 * k + 2])
        s[k + 1] = rk4_step(P, s[k], uf[k], dt, r0, rm, r1, k1=k1)

    def step_compiled(k: int) -> None:
        kern.step(k % n, s, u, rho, zr_h, w_h, uf, cacc, ft, acc, defl)

    return step_compiled if compiled else step_numpy


def dofc_math(ctrl, dt: float, compiled: bool) -> Callable[[int], None]:
    """One corner's DofcRuntime step alone, a sample delivered every h."""
    from can_hil.control.dofc import discretize
    from can_hil.control.runtime import DofcRuntime

    rt = DofcRuntime(discretize(ctrl, dt))
    step = rt.step if compiled else rt.step_blend
    y = np.array([0.5, 0.01])

    def run(k: int) -> None:
        if k % rt.sps == 5:
            rt.on_sample(rt.k // rt.sps, y)
        step(0.5 + 0.4 * np.sin(0.001 * k))

    return run


def actuator(sc, ctrl, shm: str, corners, compiled: bool) -> Callable[[int], None]:
    """One step of emulator/actuator_ecu.py's loop body for `corners`, one delivered
    sample per corner every h (numpy step_blend or the compiled step)."""
    dt = sc.step_s
    loops = [Loop(sc, ctrl, shm, "numpy", c) for c in corners]
    bus = StubBus()
    t0 = 1000.0
    for lp in loops:
        lp.start(t0)
        if not compiled:
            lp.rt.step = lp.rt.step_blend  # type: ignore[method-assign]
    sps = loops[0].sps
    n = loops[0].n
    counters = [0] * len(loops)

    def step(k: int) -> None:
        k %= n
        if k == 0:  # a new scene: fresh gates and controllers
            for lp in loops:
                lp.gate.last_seq, lp.gate.e2e.last = None, None
                lp.rt.reset()
        t = t0 + k * dt
        for lp in loops:
            lp.begin_step(k)
        if k % sps == 0:
            for j, lp in enumerate(loops):
                i = k // sps
                m = fr.as_delivered(
                    fr.encode_sensor_sample(i, 0.5 * np.sin(0.1 * i), 0.01 * np.cos(0.1 * i),
                                            counters[j], clip=True, corner=lp.corner)
                )  # fmt: skip
                counters[j] = (counters[j] + 1) % 16
                lp.on_sample(fr.decode(m), m.arbitration_id, t, k, k)
        for lp in loops:
            lp.end_step(k, t, bus, k % 20 == 0)

    return step


def sensor(sc, ctrl, shm: str) -> Callable[[int], None]:
    """One sample of emulator/sensor_ecu.py's loop body (corner FL), every sample released."""
    trig = EventTrigger(0.0, ctrl.trigger.Omega)  # time triggering: the worst case
    io = RigIO(shm, corner="FL")
    bus = StubBus()
    ctr = [0, 0]

    def step(i: int) -> None:
        p = io.read_plant()
        y = np.array([p.accel, p.defl])
        if trig.check(y):
            bus.send(fr.encode_sensor_sample(i, y[0], y[1], ctr[0], clip=True, corner="FL"))
            ctr[0] = (ctr[0] + 1) % 16
        if i % 5 == 0:
            bus.send(fr.encode_sensor_alive(ctr[1], i, i, i + 1, corner="FL"))
            ctr[1] = (ctr[1] + 1) % 16

    return step


def shaper(sc, ctrl) -> Callable[[int], None]:
    """One frame through Shaper.offer and pop_due (the four corners in turn)."""
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    t0 = 1000.0
    sh = Shaper(h, tau_m, tau_M, sc.seed, t0)
    msgs = [
        [fr.encode_sensor_sample(i, 0.1, 0.01, i % 16, clip=True, corner=c) for c in CORNERS]
        for i in range(200)
    ]

    def step(f: int) -> None:
        i, j = divmod(f, 4)
        rx = t0 + i * h + 1e-4
        sh.offer(msgs[i % 200][j], rx)
        sh.pop_due(rx)

    return step


def rig_quarter(sc, shm: str) -> Callable[[int], None]:
    """One step of emulator/rig.py's loop body."""
    dt = sc.step_s
    plant = discretize_plant(sc.plant, dt)
    _, rho, w = sc.exogenous(dt)
    n = rho.size
    road_term = plant.road_input(w)
    io = RigIO(shm)
    X = np.zeros((n + 1, 4))
    U = np.zeros(n)
    x = [X[0]]

    def step(k: int) -> None:
        k %= n
        kc, u, _ = io.read_command()
        uf = rho[k] * u
        accel = float(plant.C1[0] @ x[0] + plant.D1[0] * uf)
        io.write_plant(k, k * dt, accel, float(x[0][0]), u, uf, float(rho[k]))
        U[k] = u
        x[0] = plant.Phi @ x[0] + plant.Gu * uf + road_term[k]
        X[k + 1] = x[0]

    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed block")
    ap.add_argument("--repeat", type=int, default=3, help="timed blocks, the best counts")
    a = ap.parse_args()
    full = scn.load(str(ROOT / "scenarios/vehicle-bump-both.toml"))
    quarter = scn.load(str(ROOT / "scenarios/bump.toml"))
    ctrl = ctl.load("paper")
    h = ctrl.network.h
    shm = f"can-hil-bench-nodes-{os.getpid()}"
    block = RigIO(shm, create=True)
    try:
        print(
            f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; {a.steps} steps"
            f" per block, best of {a.repeat}; CPU us per step (time.process_time)"
        )
        n = round(full.duration_s / full.step_s)
        rows = [
            ("7-DOF step math only (actuator + RK4)", plant_math(full, n, False),
             plant_math(full, n, True), 0.0),
            ("DOFC step math only, one corner", dofc_math(ctrl, full.step_s, False),
             dofc_math(ctrl, full.step_s, True), 0.0),
            ("rig full car, per 1 ms step", rig_full(full, shm, n, False),
             rig_full(full, shm, n, True), 1.0),
            ("actuator 4 corners, per 1 ms step", actuator(full, ctrl, shm, CORNERS, False),
             actuator(full, ctrl, shm, CORNERS, True), 1.0),
            ("sensor 1 corner, per sample", sensor(full, ctrl, shm), None, 4 * full.step_s / h),
            ("shaper, per frame", shaper(full, ctrl), None, 4 * full.step_s / h),
            ("rig quarter car, per 1 ms step", rig_quarter(quarter, shm), None, 0.0),
            ("actuator quarter car, per 1 ms step", actuator(quarter, ctrl, shm, (None,), False),
             actuator(quarter, ctrl, shm, (None,), True), 0.0),
        ]  # fmt: skip
        print("| node step | before us | after us | before / after |")
        print("| --- | --- | --- | --- |")
        per_ms = [0.0, 0.0]  # full car: CPU us per 1 ms of scene, before and after
        for name, before, after, rate in rows:
            b = best_us(before, a.steps, a.repeat)
            f = best_us(after, a.steps, a.repeat) if after is not None else b
            ratio = f"{b / f:.1f}x" if after is not None else "(one path)"
            print(f"| {name} | {b:.1f} | {f:.1f} | {ratio} |", flush=True)
            per_ms[0] += rate * b
            per_ms[1] += rate * f
        print(
            "\nfull car, CPU per 1 ms of scene (rig + 4-corner actuator + 4 sensors at 1/h"
            f" + shaper at 4/h): before {per_ms[0]:.0f} us, after {per_ms[1]:.0f} us of"
            f" 2000 us (2 cores): {per_ms[0] / 20:.0f} % -> {per_ms[1] / 20:.0f} % of the"
            f" machine, headroom {2000 - per_ms[1]:.0f} us per ms"
            f" ({per_ms[0] / per_ms[1]:.1f}x less CPU)"
        )
    finally:
        # the attachments above (same process) took the block off this process's resource
        # tracker; put it back so that unlinking it does not confuse the tracker
        resource_tracker.register(block.shm._name, "shared_memory")  # type: ignore[attr-defined]
        block.close(unlink=True)


if __name__ == "__main__":
    main()
