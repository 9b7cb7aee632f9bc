"""The offline full car re-run with an emulated run's network events, as its ECUs saw them.

The full-vehicle counterpart of orchestrator.replay_offline: per corner exactly
the samples that corner's sensor ECU released (sensor-<c>-*.json `released_seq`),
each applied at the step it reached the corner's actuator loop (actuator-<c>.npz
`valid_samples`: seq, arrival step), the controller stepped as the actuator ECU
steps it (its law from actuator-<c>.json, on y as the SensorSample<c> frame
carries it through the DBC, on rho measured from the previous step's forces,
actuator_ecu.RhoMeter), and the plant stepped as the rig steps it
(emulator/vehicle_rig.py: the same model/vehicle.py actuator, derivative and
RK4 step, in the same order).  What remains of a difference is the emulator's
timing: none in virtual time (equal to rounding), the rig's and the ECUs'
lateness in real time.
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from can_hil.control.controller import Controller
from can_hil.model.scenario import Scenario


def replay_vehicle(sc: Scenario, ctrl: Controller, out: Path) -> dict[str, Any] | None:
    """Heave, pitch, roll RMS (m/s^2, rad/s^2) of the replay and its packet counts per
    corner; None when a corner has no actuator or sensor record."""
    from can_hil.can import frames as fr
    from can_hil.control.delay import DISTRIBUTIONS, ReplayDelay
    from can_hil.control.network import network_bounds
    from can_hil.control.trigger import ReplayTrigger
    from can_hil.emulator.actuator_ecu import RhoMeter
    from can_hil.firmware.runtime import make_runtime
    from can_hil.model.tracks import Tracks
    from can_hil.model.vehicle import (
        CORNERS,
        NQ,
        Actuator,
        arrays,
        corner_seeds,
        derivative,
        rk4_step,
    )
    from can_hil.model.vehicle_setup import VehicleSetup
    from can_hil.sim.metrics import rms

    vs = sc.vehicle or VehicleSetup(model="full")
    p = vs.params
    P = arrays(p)
    dt = sc.step_s
    n = round(sc.duration_s / dt)
    t = np.arange(n + 1) * dt
    tr = Tracks(sc.road, vs.tracks, p.wheelbase, p.track_f, vs.coherence_kappa)
    zr_h, w_h = tr.wheels(np.arange(2 * n + 1) * (dt / 2))
    rho = np.stack(
        [np.asarray(f(t[:-1]), dtype=float) for f in vs.fault_profiles(sc.fault_spec)], 1
    )
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    sps = round(h / dt)
    dist = sc.delay if sc.delay in DISTRIBUTIONS else "uniform"
    seeds = corner_seeds(sc.seed)
    rts, nets, trigs, meters, safes = [], [], [], [], []
    for j, c in enumerate(CORNERS):
        pa, pj = out / f"actuator-{c}.npz", out / f"actuator-{c}.json"
        sensors = sorted(out.glob(f"sensor-{c}-*.json"))
        if not pa.exists() or not sensors:
            return None
        with np.load(pa) as a:
            acc_rows = a["valid_samples"]
        released: set[int] = set()
        for f in sensors:
            released.update(int(q) for q in json.loads(f.read_text()).get("released_seq", []))
        released.update(int(r[0]) for r in acc_rows)  # reached the actuator: released
        aj = json.loads(pj.read_text()) if pj.exists() else {}
        rts.append(make_runtime(ctrl, dt, aj.get("law", "numpy")))
        safes.append({round(t / dt): what for t, what in aj.get("events", [])})
        arrivals = {int(r[0]) * sps: int(r[1]) for r in acc_rows}
        nets.append(
            ReplayDelay(arrivals, tau_m, tau_M, seed=seeds[j], distribution=dist, lost="drop")
        )
        trigs.append(ReplayTrigger(ctrl.trigger.eps, ctrl.trigger.Omega, released))
        meters.append(RhoMeter(ctrl.rho_bounds[1]))

    def carry(i: int, y: np.ndarray, c: str) -> np.ndarray:  # y as SensorSample<c> has it
        m = fr.encode_sensor_sample(i, float(y[0]), float(y[1]), 0, clip=True, corner=c)
        d = fr.decode(m)
        return np.array([float(d["BodyAccel"]), float(d["SuspDefl"])])

    act = Actuator(p, dt)
    s = np.zeros((n + 1, 2 * NQ))
    acc, cacc, ft = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 4))
    u, uf = np.zeros((n, 4)), np.zeros((n, 4))
    pending: list[deque[tuple[int, int, np.ndarray]]] = [deque() for _ in CORNERS]
    limit = sc.duration_s - 1e-12
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n):
            for j in range(4):
                ev = safes[j].get(k)
                if ev == "enter_safe":
                    rts[j].enter_safe()
                elif ev == "exit_safe":
                    rts[j].exit_safe()
                while pending[j] and pending[j][0][0] <= k:
                    _, i, y = pending[j].popleft()
                    if not rts[j].safe:
                        rts[j].on_sample(i, y)
                prev = (float(u[k - 1, j]), float(uf[k - 1, j])) if k else (0.0, 0.0)
                u[k, j] = rts[j].step(meters[j].update(*prev))
            uf[k] = act.apply(u[k], rho[k])
            r0 = (zr_h[2 * k], w_h[2 * k])
            k1, cacc[k], ft[k] = derivative(P, s[k], uf[k], *r0)
            acc[k] = k1[NQ : NQ + 3]
            if k % sps == 0 and (k // sps) * h < limit:
                i = k // sps
                d = P.T @ s[k, :3] - s[k, 3:NQ]
                for j, c in enumerate(CORNERS):
                    y = np.array([cacc[k, j], d[j]])
                    if trigs[j].check(y):
                        arr, _ = nets[j].schedule_steps(k, dt)
                        if arr >= 0:  # -1: it never reached the corner's controller
                            pending[j].append((arr, i, carry(i, y, c)))
            rm, r1 = (zr_h[2 * k + 1], w_h[2 * k + 1]), (zr_h[2 * k + 2], w_h[2 * k + 2])
            s[k + 1] = rk4_step(P, s[k], uf[k], dt, r0, rm, r1, k1=k1)
    heave, pitch, roll = acc.T
    return {
        "heave_rms_mps2": rms(heave),
        "pitch_rms_radps2": rms(pitch),
        "roll_rms_radps2": rms(roll),
        "transmitted": {c: trigs[j].released for j, c in enumerate(CORNERS)},
        "matched": {c: nets[j].matched for j, c in enumerate(CORNERS)},
        "unmatched": {c: nets[j].unmatched for j, c in enumerate(CORNERS)},
        "trigger_disagreements": {c: trigs[j].disagreements for j, c in enumerate(CORNERS)},
        "source": "sensor-<c>-*.json released_seq and actuator-<c>.npz valid_samples (seq, "
        "arrival step) replayed on the full car step by step with the run's control law, "
        "DBC-quantized y and measured rho",
    }
