"""Offline closed loop: plant + fault + sampler + trigger + delay + ZOH + DOFC.

Everything runs on one fixed step dt (default 1 ms, must divide h):
the plant is discretized exactly (force held over the step, road rate
first-order held), the DOFC is the same DiscreteDofc the actuator ECU runs,
packets arrive at grid steps (delays rounded to the grid, kept in
[tau_m, tau_M]), and the delayed controller state follows eq. 12 via
control.history.SampleHistory.  The per-step transition of the stacked
state z = [x, xt, xd, ytilde] is precomputed in blocks, so the Python loop
does one small matrix-vector product per step.

With ``runtime=`` (any control.runtime.ControllerRuntime: the numpy
DofcRuntime or the generated C step) the same plant, trigger, delay draws and
packet grid run step by step with that runtime in place of the batched DOFC.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from can_hil.control.controller import Controller
from can_hil.control.delay import BoundedDelay
from can_hil.control.dofc import discretize
from can_hil.control.history import SampleHistory, ring_length
from can_hil.control.network import delay_law, network_bounds
from can_hil.control.runtime import ControllerRuntime
from can_hil.control.trigger import EventTrigger
from can_hil.errors import DivergenceError, InputError
from can_hil.model.plant import discretize_plant, normalized_tyre_load
from can_hil.model.scenario import Scenario

BLOCK = 8192  # steps per precomputed block (bounds memory on long runs)
# A plant state (m, m/s) beyond this has left the physics: the loop is unstable.
DIVERGED = 1e6


def check_finite_state(z: np.ndarray, t0: float, dt: float, name: str) -> None:
    """Raise DivergenceError if a state row of z (rows t0, t0 + dt, ...) is non-finite or huge."""
    z = np.atleast_2d(z)
    bad = ~np.all(np.isfinite(z) & (np.abs(z) <= DIVERGED), axis=1)
    if not bad.any():
        return
    k = int(np.argmax(bad))
    row = z[k]
    what = (
        "non-finite state"
        if not np.all(np.isfinite(row))
        else f"state magnitude {float(np.max(np.abs(row))):.3g} > {DIVERGED:g}"
    )
    raise DivergenceError(
        f"run diverged: controller {name!r}, {what} at t = {t0 + k * dt:.3f} s "
        "(unstable closed loop); no metrics"
    )


@dataclass
class SimResult:
    """Time series on the step grid t = k dt, k = 0..N-1 (SI units)."""

    scenario: Scenario
    controller_name: str
    t: np.ndarray  # s
    accel: np.ndarray  # m/s^2, sprung-mass acceleration y[0]
    deflection: np.ndarray  # m, zs - zu
    tyre_load: np.ndarray  # 1, kt (zu - zr) / ((ms + mu) g)
    u: np.ndarray  # N, commanded force
    uf: np.ndarray  # N, force delivered by the faulty actuator
    rho: np.ndarray  # 1, actuator effectiveness
    zr: np.ndarray  # m, road
    x: np.ndarray  # (N+1, 4) plant state
    sampled: int  # sampling instants offered to the trigger
    release_seq: np.ndarray  # sample index i of each released packet
    release_time: np.ndarray  # s, i h
    arrival_time: np.ndarray  # s, t_k (may lie past the end of the run)
    requested_delay: np.ndarray  # s, drawn delay before grid rounding / ordering
    missing_history: int = 0

    @property
    def transmitted(self) -> int:
        return int(self.release_seq.size)

    @property
    def delay(self) -> np.ndarray:
        return self.arrival_time - self.release_time


def simulate(
    sc: Scenario,
    ctrl: Controller | None,
    dt: float | None = None,
    runtime: ControllerRuntime | None = None,
    delay: BoundedDelay | None = None,
    trigger: EventTrigger | None = None,
    measure: Callable[[float, float], float] | None = None,
    carry: Callable[[int, np.ndarray], np.ndarray] | None = None,
    safe: dict[int, str] | None = None,
) -> SimResult:
    """Run scenario `sc` with controller `ctrl` (None = passive, u = 0).

    runtime: run step by step with this controller runtime (its step dt) instead
    of the batched DOFC; then tau_m must be at least one step.
    delay: the network's delay (default: the scenario's seeded BoundedDelay);
    a ReplayDelay re-runs the arrivals an emulated run recorded.
    trigger: the event trigger (default: the controller's); a ReplayTrigger
    re-runs the release decisions an emulated run made.
    measure (with runtime): the rho the controller steps with, from the previous step's
    (applied force N, delivered force N) as an ECU measures it (default: the true rho);
    carry (with runtime): sample i's y as the packet carries it (default: exact);
    safe (with runtime): step -> "enter_safe" | "exit_safe", the supervision's decisions
    a run recorded (a packet delivered in the safe state is dropped); a delay's arrival
    step -1 (ReplayDelay lost="drop") is a packet that never arrives.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        if runtime is not None:
            if ctrl is None:
                raise InputError("a controller runtime needs its controller")
            return _simulate_stepwise(sc, ctrl, runtime, delay, trigger, measure, carry, safe)
        return _simulate_batched(sc, ctrl, dt, delay, trigger)


def _simulate_batched(
    sc: Scenario,
    ctrl: Controller | None,
    dt: float | None,
    net: BoundedDelay | None = None,
    trigger: EventTrigger | None = None,
) -> SimResult:
    name = ctrl.name if ctrl is not None else "passive"
    dt = sc.step_s if dt is None else dt
    plant = discretize_plant(sc.plant, dt)
    t, rho, w = sc.exogenous(dt)
    n_steps = rho.size
    road_term = plant.road_input(w)

    active = ctrl is not None
    if ctrl is not None:
        h, tau_m, tau_M = network_bounds(sc, ctrl)
        dd = discretize(ctrl, dt)
        if not (np.all(np.isfinite(dd.K)) and np.all(np.isfinite(dd.Df))):
            raise DivergenceError(
                f"run diverged: controller {name!r} discretizes to non-finite matrices "
                f"at step {dt:g} s (unstable or overflowing gains); no metrics"
            )
        sps = dd.steps_per_sample
        trig = trigger or EventTrigger(ctrl.trigger.eps, ctrl.trigger.Omega)
        delay = net if net is not None else delay_law(sc, h, tau_m, tau_M)
        nc = ctrl.nc
    else:
        sps, nc = 1, 4
    # stacked state z = [x, xt, xd, ytilde, 1]; xd, ytilde and 1 are carried by identity rows
    ix, ixt, ixd, iyt, ione = 0, 4, 4 + nc, 4 + 2 * nc, 4 + 2 * nc + 2
    nz = ione + 1
    Z = np.zeros((n_steps + 1, nz))
    Z[:, ione] = 1.0
    Dfk_all = np.zeros((n_steps, nc))

    hist = SampleHistory(nc, 2, sps, ring_length(h, tau_M) if active else 1)
    pending: deque[tuple[int, int, np.ndarray, float]] = deque()
    log: list[tuple[int, float, float, float]] = []
    sampled = 0
    sample_limit = sc.duration_s - 1e-12
    C1, D1 = plant.C1, plant.D1

    for b0 in range(0, n_steps, BLOCK):
        b1 = min(b0 + BLOCK, n_steps)
        MN = np.zeros((b1 - b0, nz, nz))
        MN[:, ix:ixt, ix:ixt] = plant.Phi
        MN[:, ix:ixt, ione] = road_term[b0:b1]
        MN[:, ixd:, ixd:] = np.eye(nz - ixd)
        if active:
            K, Df = dd.blend(rho[b0:b1])
            Dfk_all[b0:b1] = Df
            MN[:, ix:ixt, ixt:ixd] = (rho[b0:b1, None, None] * plant.Gu[None, :, None]) * Df[
                :, None, :
            ]
            MN[:, ixt:ixd, ixt:ione] = K
        else:
            MN[:, ixt:ixd, ixt:ixd] = np.eye(nc)
        for k in range(b0, b1):
            z = Z[k]
            if active:
                if k % sps == 0:
                    i = k // sps
                    hist.record(i, z[ixt:ixd])
                    if i * h < sample_limit:
                        y = C1 @ z[:4] + D1 * (rho[k] * (Dfk_all[k] @ z[ixt:ixd]))
                        sampled += 1
                        if trig.check(y):
                            arr, tau = delay.schedule_steps(k, dt)
                            pending.append((arr, i, y, tau))
                            log.append((i, i * h, arr * dt, tau))
                while pending and pending[0][0] <= k:
                    _, i_k, y, _ = pending.popleft()
                    hist.deliver(i_k, y, k)
                    z[iyt:ione] = y
                if hist.new_piece(k):
                    z[ixd:iyt] = hist.delayed(k)
            np.dot(MN[k - b0], z, out=Z[k + 1])
        check_finite_state(Z[b0 + 1 : b1 + 1, :ixd], (b0 + 1) * dt, dt, name)

    S = Z[:, :ixd]
    x = S[:, :4]
    u = np.einsum("ki,ki->k", Dfk_all, S[:-1, 4:]) if active else np.zeros(n_steps)
    uf = rho * u
    accel = plant.C1[0] @ x[:-1].T + plant.D1[0] * uf
    return _result(sc, name, t, x, u, rho, accel, sampled, log, hist.missing)


def _result(
    sc: Scenario,
    name: str,
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    rho: np.ndarray,
    accel: np.ndarray,
    sampled: int,
    log: list[tuple[int, float, float, float]],
    missing: int,
) -> SimResult:
    arr = np.array(log, dtype=float).reshape(-1, 4)
    return SimResult(
        scenario=sc,
        controller_name=name,
        t=t[:-1],
        accel=accel,
        deflection=x[:-1, 0],
        tyre_load=normalized_tyre_load(x[:-1], sc.plant),
        u=u,
        uf=rho * u,
        rho=rho,
        zr=np.asarray(sc.road.zr(t[:-1]), dtype=float),
        x=x,
        sampled=sampled,
        release_seq=arr[:, 0].astype(np.int64),
        release_time=arr[:, 1],
        arrival_time=arr[:, 2],
        requested_delay=arr[:, 3],
        missing_history=missing,
    )


def _simulate_stepwise(
    sc: Scenario,
    ctrl: Controller,
    rt: ControllerRuntime,
    net: BoundedDelay | None = None,
    trigger: EventTrigger | None = None,
    measure: Callable[[float, float], float] | None = None,
    carry: Callable[[int, np.ndarray], np.ndarray] | None = None,
    safe: dict[int, str] | None = None,
) -> SimResult:
    """The closed loop one step at a time with the controller runtime `rt`.

    Per step k: deliver the packets due at k, u = rt.step(rho[k]), at a
    sampling instant take y = C1 x + D1 rho u and offer it to the trigger, then
    advance the plant.  A packet is never delivered in the step it was sampled.
    """
    dt = rt.dd.dt
    plant = discretize_plant(sc.plant, dt)
    t, rho, w = sc.exogenous(dt)
    n = rho.size
    road_term = plant.road_input(w)
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    if tau_m < dt:
        raise InputError("a step-by-step run needs tau_m >= one step")
    trig = trigger or EventTrigger(ctrl.trigger.eps, ctrl.trigger.Omega)
    delay = net if net is not None else delay_law(sc, h, tau_m, tau_M)
    sps = rt.sps
    x = np.zeros((n + 1, 4))
    u = np.zeros(n)
    pending: deque[tuple[int, int, np.ndarray]] = deque()
    log: list[tuple[int, float, float, float]] = []
    sampled = 0
    limit = sc.duration_s - 1e-12
    rt.reset()
    u_prev = uf = 0.0
    for k in range(n):
        ev = None if safe is None else safe.get(k)
        if ev == "enter_safe":
            rt.enter_safe()
        elif ev == "exit_safe":
            rt.exit_safe()
        while pending and pending[0][0] <= k:
            _, i, y = pending.popleft()
            if not rt.safe:
                rt.on_sample(i, y)
        u[k] = rt.step(float(rho[k]) if measure is None else measure(u_prev, float(uf)))
        uf = rho[k] * u[k]
        u_prev = float(u[k])
        if k % sps == 0 and (k // sps) * h < limit:
            i = k // sps
            y = plant.C1 @ x[k] + plant.D1 * uf
            sampled += 1
            if trig.check(y):
                arr, tau = delay.schedule_steps(k, dt)
                if arr >= 0:
                    pending.append((arr, i, y if carry is None else carry(i, y)))
                log.append((i, i * h, arr * dt if arr >= 0 else float("nan"), tau))
        x[k + 1] = plant.Phi @ x[k] + plant.Gu * uf + road_term[k]
        if k % BLOCK == BLOCK - 1 or k == n - 1:
            k0 = k - k % BLOCK
            check_finite_state(x[k0 + 1 : k + 2], (k0 + 1) * dt, dt, ctrl.name)
    accel = plant.C1[0] @ x[:-1].T + plant.D1[0] * (rho * u)
    return _result(sc, ctrl.name, t, x, u, rho, accel, sampled, log, rt.missing_history)
