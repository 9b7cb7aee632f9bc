"""Offline full-vehicle closed loop: four corners, each with its own network loop.

Per corner (FL, FR, RL, RR): a sensor that samples the corner's quarter-car
outputs y = [body vertical acceleration at the corner (m/s^2), suspension
deflection (m)] every h, its own EventTrigger, its own BoundedDelay (seed
SeedSequence([scenario seed, corner index]) unless given), and its own
controller runtime (control.runtime.DofcRuntime: the event-driven ZOH and the
eq. 12 history), fed the corner's own rho.  With `[network] delay = "canbus"` the four corners
share one modeled CAN bus instead (control/busdelay.py VehicleBusDelay): each
released sample is its corner's SensorSample<c> frame, arbitrating with the
other corners' and the background; its delay is where the model says the
transmission ended.  The step order is that of
sim/simulate.py `_simulate_stepwise`: deliver the packets due at step k,
u = runtime.step(rho), apply the actuator (model/vehicle.py Actuator: lag,
fault, saturation), at a sampling instant sample y with that force and offer
it to the trigger, then advance the plant one RK4 step with the force held.

Cost: each step's math is compiled (model/vehicle_kernel.py for the actuator
and the 7-DOF RK4 step, DofcRuntime.step for each corner's controller), so a
10 s scene at 1 kHz costs ~0.3 s of CPU on a 2 GHz EPYC core instead of ~3-6 s
in numpy, where call overhead on 4- and 14-element arrays was most of the
time (benchmarks/bench_vehicle.py prints both).  compiled=False runs the numpy
step (model/vehicle.py, DofcRuntime.step_blend): the earlier simulator's
numbers bit for bit, the reference tests/test_vehicle_kernel.py holds the
compiled path to (1e-9 relative; they differ by summation order, ~1e-12).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from can_hil.control.busdelay import VehicleBusDelay
from can_hil.control.controller import Controller
from can_hil.control.delay import BoundedDelay, arrival_steps, grid_bounds
from can_hil.control.dofc import DiscreteDofc, discretize
from can_hil.control.history import ring_length
from can_hil.control.network import network_bounds
from can_hil.control.runtime import DofcRuntime
from can_hil.control.trigger import EventTrigger
from can_hil.errors import DivergenceError, InputError
from can_hil.model.network import CanBusConfig
from can_hil.model.scenario import Scenario
from can_hil.model.tracks import Tracks
from can_hil.model.vehicle import (
    CORNERS,
    NQ,
    Actuator,
    Vehicle,
    arrays,
    corner_seeds,
    derivative,
    rk4_step,
)
from can_hil.model.vehicle_kernel import VehicleKernel
from can_hil.model.vehicle_setup import VehicleSetup
from can_hil.sim.simulate import DIVERGED


class _CornerLink:
    """Sensor -> trigger -> bounded in-order delay -> runtime, for one corner."""

    def __init__(
        self, dd: DiscreteDofc, tau: tuple[float, float, float], sc, seed, compiled: bool = True
    ):
        h, tau_m, tau_M = tau
        if tau_m < dd.dt:
            raise InputError("a full-vehicle run needs tau_m >= one step")
        ctrl = dd.controller
        self.rt = DofcRuntime(dd, history=ring_length(h, tau_M))
        self.step_rt = self.rt.step if compiled else self.rt.step_blend
        self.trig = EventTrigger(ctrl.trigger.eps, ctrl.trigger.Omega)
        # delay = "canbus": the shared bus model decides (simulate_vehicle), not a draw
        self.delay = (
            None
            if sc.delay == "canbus"
            else BoundedDelay(tau_m, tau_M, seed=seed, distribution=sc.delay)
        )
        self.last_arrival = -np.inf
        self.pending: deque[tuple[int, int, np.ndarray]] = deque()
        self.sampled = 0
        self.sent = 0

    def step(self, k: int, rho: float) -> float:
        while self.pending and self.pending[0][0] <= k:
            _, i, y = self.pending.popleft()
            self.rt.on_sample(i, y)
        return self.step_rt(rho)

    def sample(self, k: int, i: int, y: np.ndarray, dt: float) -> bool:
        """Offer sample i (step k) to the trigger; True when released."""
        self.sampled += 1
        if not self.trig.check(y):
            return False
        self.sent += 1
        if self.delay is not None:
            arr, _ = self.delay.schedule_steps(k, dt)
            self.pending.append((arr, i, y.copy()))
        return True

    def arrive(
        self, k: int, i: int, y: np.ndarray, tau: float, dt: float, bounds: tuple[int, int]
    ) -> None:
        """Sample i taken at step k delivered after tau (s) by the bus model (bounds: the
        grid points of [tau_m, tau_M], delay.grid_bounds)."""
        arr = int(arrival_steps(k, tau, dt, bounds[0], bounds[1], self.last_arrival))
        self.last_arrival = arr
        self.pending.append((arr, i, y))


@dataclass
class VehicleResult:
    """Time series on t = k dt, k = 0..N-1 (SI); corner arrays (N, 4) in FL, FR, RL, RR."""

    scenario: Scenario
    controller_name: str
    params: Vehicle
    t: np.ndarray  # s
    s: np.ndarray  # (N+1, 14) state
    acc: np.ndarray  # (N, 3) heave m/s^2, pitch rad/s^2, roll rad/s^2
    corner_acc: np.ndarray  # (N, 4) m/s^2, body vertical acceleration at each corner
    deflection: np.ndarray  # (N, 4) m, zs - zu
    tyre_force: np.ndarray  # (N, 4) N, vertical tyre force
    tyre_load: np.ndarray  # (N, 4) 1, kt (zu - zr) / F0 (the quarter car's normalization)
    u: np.ndarray  # (N, 4) N, commanded force
    uf: np.ndarray  # (N, 4) N, applied force
    rho: np.ndarray  # (N, 4) 1
    zr: np.ndarray  # (N, 4) m, road under each wheel
    sampled: np.ndarray  # (4,)
    transmitted: np.ndarray  # (4,)
    missing_history: int = 0
    # delay = "canbus": the bus model's record (bus_record()), else None
    network: dict | None = None


def simulate_vehicle(
    sc: Scenario,
    ctrl: Controller | None,
    setup: VehicleSetup | None = None,
    *,
    seeds: list[int] | None = None,
    identical_road: bool = False,
    x0: np.ndarray | None = None,
    dt: float | None = None,
    compiled: bool = True,
) -> VehicleResult:
    """Run scenario `sc` on the full vehicle, the same controller at every corner
    (None = passive).  setup: plant, tracks, per-corner faults (default: the
    scenario's [vehicle] table, else the default Vehicle); seeds: the four
    corners' delay seeds (default corner_seeds(sc.seed)); identical_road: the
    left road under all four wheels at once (no wheelbase delay, for the
    quarter-car limit); x0: initial state (14,) (default rest); compiled: the
    step's plant and controllers as compiled kernels (model/vehicle_kernel.py,
    DofcRuntime.step), else in numpy (model/vehicle.py derivative, rk4_step,
    Actuator; DofcRuntime.step_blend), the reference they are tested against."""
    vs = setup if setup is not None else (sc.vehicle or VehicleSetup(model="full"))
    p = vs.params
    P = arrays(p)
    dt = sc.step_s if dt is None else float(dt)
    n = round(sc.duration_s / dt)
    if n < 1:
        raise InputError(f"duration {sc.duration_s} s is shorter than one step {dt} s")
    t = np.arange(n + 1) * dt
    tr = Tracks(sc.road, vs.tracks, p.wheelbase, p.track_f, vs.coherence_kappa, identical_road)
    th = np.arange(2 * n + 1) * (dt / 2)  # the grid and the RK4 midpoints
    zr_h, w_h = tr.wheels(th)
    profiles = vs.fault_profiles(sc.fault_spec)
    rho = np.stack([np.asarray(f(t[:-1]), dtype=float) for f in profiles], 1)
    name = "passive" if ctrl is None else ctrl.name
    links: list[_CornerLink] = []
    sps, h = 1, 0.0
    if ctrl is not None:
        tau = network_bounds(sc, ctrl)
        h = tau[0]
        seeds = corner_seeds(sc.seed) if seeds is None else list(seeds)
        if len(seeds) != 4:
            raise InputError(f"a full vehicle needs 4 delay seeds, got {len(seeds)}")
        dd = discretize(ctrl, dt)
        links = [_CornerLink(dd, tau, sc, sd, compiled) for sd in seeds]
        sps = links[0].rt.sps
    bus: VehicleBusDelay | None = None
    if links and sc.delay == "canbus":  # refused here when a corner's worst case > tau_M
        bus = VehicleBusDelay(sc.canbus or CanBusConfig(), *tau, seed=sc.seed)
        bus.account_until = sc.duration_s
        bounds = grid_bounds(tau[1], tau[2], dt)
        taus: list[list[tuple[int, float]]] = [[] for _ in CORNERS]
    act = Actuator(p, dt)
    kern = VehicleKernel(p, P, dt, limit=DIVERGED) if compiled else None
    s = np.zeros((n + 1, 2 * NQ))
    if x0 is not None:
        s[0] = np.asarray(x0, dtype=float).reshape(2 * NQ)
    acc = np.zeros((n, 3))
    cacc, ft, dk = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    u, uf = np.zeros((n, 4)), np.zeros((n, 4))
    rho_rows = rho.tolist()  # Python floats: what each corner's runtime is fed
    limit = sc.duration_s - 1e-12
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n):
            if links:
                rk = rho_rows[k]
                u[k] = [lk.step(k, rk[j]) for j, lk in enumerate(links)]
            if kern is not None:
                ok = kern.step(k, s, u, rho, zr_h, w_h, uf, cacc, ft, acc, dk)
                d = dk[k]
            else:
                uf[k] = act.apply(u[k], rho[k])
                r0 = (zr_h[2 * k], w_h[2 * k])
                k1, cacc[k], ft[k] = derivative(P, s[k], uf[k], *r0)
                acc[k] = k1[NQ : NQ + 3]
                d = P.T @ s[k, :3] - s[k, 3:NQ]
                rm, r1 = (zr_h[2 * k + 1], w_h[2 * k + 1]), (zr_h[2 * k + 2], w_h[2 * k + 2])
                s[k + 1] = rk4_step(P, s[k], uf[k], dt, r0, rm, r1, k1=k1)
                ok = bool(np.all(np.abs(s[k + 1]) <= DIVERGED))
            if not ok:
                raise DivergenceError(
                    f"run diverged: controller {name!r} on the full vehicle, state beyond "
                    f"{DIVERGED:g} or non-finite at t = {(k + 1) * dt:.3f} s; no metrics"
                )
            if links and k % sps == 0 and (k // sps) * h < limit:
                for j, lk in enumerate(links):
                    y = np.array([cacc[k, j], d[j]])
                    if lk.sample(k, k // sps, y, dt) and bus is not None:
                        bus.offer(j, k * dt, (k, k // sps, y))
                if bus is not None:
                    # every frame queued before the next instant's (its time + base) is known
                    for j, _, (ks, i, y), tau_s in bus.advance((k + sps) * dt + bus.base - 1e-9):
                        links[j].arrive(ks, i, y, tau_s, dt, bounds)
                        taus[j].append((i, tau_s))
    zr = zr_h[0 : 2 * n : 2]
    defl = (s[:-1, :3] @ P.T.T) - s[:-1, 3:NQ]
    return VehicleResult(
        scenario=sc,
        controller_name=name,
        params=p,
        t=t[:-1],
        s=s,
        acc=acc,
        corner_acc=cacc,
        deflection=defl,
        tyre_force=ft,
        tyre_load=P.kt * (s[:-1, 3:NQ] - zr) / P.F0,
        u=u,
        uf=uf,
        rho=rho,
        zr=zr,
        sampled=np.array([lk.sampled for lk in links] if links else [0] * 4),
        transmitted=np.array([lk.sent for lk in links] if links else [0] * 4),
        missing_history=sum(lk.rt.missing_history for lk in links),
        network=None if bus is None else bus_record(bus, taus, sc.duration_s),
    )


def bus_record(bus: VehicleBusDelay, taus: list, span_s: float) -> dict:
    """What the bus model did: per corner the samples' (index, delay s) in order, the
    analysis per corner, the bus load per frame over the run's span (s)."""
    return {
        "law": "canbus",
        "delays": {c: np.array(taus[j], dtype=float).reshape(-1, 2) for j, c in enumerate(CORNERS)},
        "analysis": {c: a.as_dict() for c, a in zip(CORNERS, bus.analyses, strict=True)},
        "tau_m_s": bus.tau_m,
        "tau_M_s": bus.tau_M,
        "bus_load": bus.bus_load(span_s),
    }


__all__ = ["CORNERS", "VehicleResult", "corner_seeds", "simulate_vehicle"]
