"""The certificate of the loop as it runs: fixed step, sampling, in-order delays, trigger.

The offline simulator and the actuator ECU run the closed loop at a fixed step dt
(1 ms): plant and DOFC discretized exactly for inputs held over the step
(`model.plant.discretize_plant`, `control.dofc.discretize`, the DOFC blended by
the weights of rho), the sensor samples every N = h/dt steps, a released sample
reaches the actuator at a step in [dm, dM] = [tau_m, tau_M]/dt after it was
taken, in order, and is applied from that step on.  That is a switched linear
system on a finite automaton, certified here without the continuous-time
delay bounds (Jensen, Wirtinger) of `design/certify.py`:

* mode (p, d): p = phase in the sampling period (0..N-1), d = how many periods
  old the held slot is.  Live state zeta = [theta; v_k; v_(k-1); ...; v_(k-d)]
  (theta = plant + controller state, v_j = slot j's value: the held one and those
  still in flight).  (p, d) is possible iff the held slot has arrived
  (d N + p >= dm) and its successor is not yet due ((d-1) N + p < dM).
* per step: theta+ = Ad theta + Bv v_(k-d) + Gw w, then arrivals advance d by
  any number allowed at the next step; at p = 0 a new slot v_(k+1) is taken.
* event trigger (eq. 16, relative to the last released sample): every period has
  a slot; a slot that is not released carries the last released value
  (v_(k+1) = v_k: the actuator keeps holding it), allowed only while
  (v_k - y)' Om (v_k - y) <= eps^2 v_k' Om v_k with y = Xi theta+; a released
  slot carries y.  Both branches with their S-procedure condition: no free
  error signal, so the trigger costs no conservatism beyond the storage function.
* storage V = zeta' P_(p,d) zeta, one P per mode; for every transition
  V(next) - V + z'z - gamma^2 w'w < 0 (z = Xi theta: body acceleration m/s^2 and
  deflection m; w = road rate m/s held over the step), so
  sum z'z dt < gamma^2 sum w'w dt from rest, for every delay and release sequence
  the network and the trigger allow, at that (constant) rho.

The solution is re-checked with numpy eigenvalues of every LMI (in the SI data,
not the solver's scaling).  Between rho grid points: the neighbouring grid
point's certificate is checked densely (a sampled check, as `design/certify.py`
says of its own).  Road input: the simulator interpolates w linearly inside a
step (FOH); here w is held (ZOH), an O(dt) difference in the input class only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from can_hil.control.controller import Controller
from can_hil.control.dofc import discretize
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar, discretize_plant

Mode = tuple[int, int]


# --------------------------------------------------------------------------- automaton


def automaton(N: int, dm: int, dM: int) -> tuple[list[Mode], list[tuple[Mode, Mode]]]:
    """Modes (p, d) and transitions of the held slot (N steps per sample, arrival
    dm..dM steps after sampling, in order; several slots may arrive in one step)."""
    if not (N >= 1 and 1 <= dm <= dM):
        raise InputError(f"need N >= 1 and 1 <= dm <= dM steps, got N={N}, dm={dm}, dM={dM}")

    def ok(p: int, d: int) -> bool:
        return d >= 0 and d * N + p >= dm and (d - 1) * N + p < dM

    dmax = dM // N + 2
    modes = [(p, d) for p in range(N) for d in range(dmax + 1) if ok(p, d)]
    trans = []
    for p, d in modes:
        p1 = (p + 1) % N
        dpre = d + (1 if p1 == 0 else 0)
        trans += [((p, d), (p1, dpre - m)) for m in range(dpre + 1) if ok(p1, dpre - m)]
    return modes, trans


# --------------------------------------------------------------------------- the step


@dataclass(frozen=True)
class StepLoop:
    """One dt step of plant + blended DOFC at a constant rho (SI).

    theta+ = Ad theta + Bv v + Gw w;  y = z = Xi theta (at the sampling step)."""

    rho: float
    dt: float
    Ad: np.ndarray  # (nt, nt)
    Bv: np.ndarray  # (nt, 2)
    Gw: np.ndarray  # (nt, 1)
    Xi: np.ndarray  # (2, nt)


def step_loop(ctrl: Controller, plant: QuarterCar, rho: float, dt: float) -> StepLoop:
    """The simulator's own step matrices (`sim.simulate`): exact ZOH plant, DOFC vertices
    discretized once and blended by rho."""
    dp = discretize_plant(plant, dt)
    dd = discretize(ctrl, dt)
    K, Df = dd.blend(rho)
    nc = ctrl.nc
    if np.abs(K[:, nc : 2 * nc]).max() > 0:
        raise InputError(
            "the sampled certificate needs Bf = 0 (a DOFC that does not feed back its own "
            "delayed state); use --method wirtinger for this controller"
        )
    n = dp.Phi.shape[0]
    Ad = np.block([[dp.Phi, rho * np.outer(dp.Gu, Df)], [np.zeros((nc, n)), K[:, :nc]]])
    Bv = np.vstack([np.zeros((n, K.shape[1] - 2 * nc)), K[:, 2 * nc :]])
    Gw = np.concatenate([dp.Gw0 + dp.Gw1, np.zeros(nc)])[:, None]
    Xi = np.hstack([dp.C1, rho * np.outer(dp.D1, Df)])
    return StepLoop(float(rho), dt, Ad, Bv, Gw, Xi)


@dataclass(frozen=True)
class Transition:
    """zeta_b = F [zeta_a; w]; the LMI of the step and, for a sampling step of an event
    trigger, the quadratic form q >= 0 of its branch (released: held slot far from y;
    not released: near)."""

    a: Mode
    b: Mode
    branch: str  # hold | release | keep
    F: np.ndarray  # (dim b, dim a + 1)
    Z: np.ndarray  # (2, dim a + 1): z of the step
    q: np.ndarray | None  # (dim a + 1, dim a + 1) or None


def transitions(L: StepLoop, N: int, dm: int, dM: int, eps: float, Om: np.ndarray) -> list:
    """Every transition of the automaton as matrices (see the module docstring)."""
    nt, ny = L.Ad.shape[0], L.Xi.shape[0]

    def dim(d: int) -> int:
        return nt + ny * (d + 1)

    _, trans = automaton(N, dm, dM)
    out = []
    for a, b in trans:
        (_, d), (p1, d1) = a, b
        na, nb = dim(d), dim(d1)
        nin = na + 1
        Th = np.zeros((nt, nin))
        Th[:, :nt] = L.Ad
        Th[:, nt + ny * d : nt + ny * (d + 1)] += L.Bv
        Th[:, na:] = L.Gw
        Z = np.zeros((ny, nin))
        Z[:, :nt] = L.Xi
        if p1 != 0:
            F = np.zeros((nb, nin))
            F[:nt] = Th
            F[nt:nb, nt:nb] = np.eye(nb - nt)
            out.append(Transition(a, b, "hold", F, Z, None))
            continue
        Y = L.Xi @ Th  # the new sample y = Xi theta+
        Vk = np.zeros((ny, nin))
        Vk[:, nt : nt + ny] = np.eye(ny)  # the last slot = the last released value
        R = Vk - Y
        q = eps**2 * Vk.T @ Om @ Vk - R.T @ Om @ R  # >= 0: the trigger may keep it
        for br in ("release", "keep") if eps > 0 else ("release",):
            F = np.zeros((nb, nin))
            F[:nt] = Th
            F[nt : nt + ny] = Y if br == "release" else Vk
            F[nt + ny : nb, nt : nb - ny] = np.eye(nb - nt - ny)
            qq = None if eps == 0 else (-q if br == "release" else q)
            out.append(Transition(a, b, br, F, Z, qq))
    return out


# --------------------------------------------------------------------------- certificate


@dataclass
class RhoCert:
    """The certificate at one constant rho."""

    rho: float
    certified: bool
    gamma: float | None  # (m/s^2, m) / (m/s), the 2-norm ratio of z to w
    status: str
    max_eig: float | None  # worst re-checked LMI eigenvalue (< 0 required), SI data
    min_P: float | None  # smallest eigenvalue of the storage matrices (> 0 required)
    time_s: float
    P: dict[Mode, np.ndarray] = field(default_factory=dict, repr=False)
    lam: list[float] = field(default_factory=list, repr=False)


def _scaling(L: StepLoop, nslot: int) -> np.ndarray:
    """Diagonal coordinates from the data only (a unit change of the state or of the
    outputs leaves the scaled problem unchanged): the gramian of the loop with the
    sample applied at once, road input."""
    import scipy.linalg as sla

    A = L.Ad + L.Bv @ L.Xi
    nt = A.shape[0]
    if np.max(np.abs(np.linalg.eigvals(A))) < 1:
        W = sla.solve_discrete_lyapunov(A, L.Gw @ L.Gw.T)
        s = np.sqrt(np.maximum(np.diag(W), 1e-300))
        sy = np.sqrt(np.maximum(np.diag(L.Xi @ W @ L.Xi.T), 1e-300))
    else:
        s, sy = np.ones(nt), np.ones(L.Xi.shape[0])
    return np.concatenate([s] + [sy] * nslot)


def _gain_estimate(L: StepLoop) -> float:
    """sup over frequency of |z/w| for the loop with each sample applied at once (a scale,
    not a bound)."""
    A = L.Ad + L.Bv @ L.Xi
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1:
        return 1.0
    I = np.eye(A.shape[0])
    ws = np.logspace(-4, math.log10(math.pi), 400)
    g = [np.linalg.norm(L.Xi @ np.linalg.solve(np.exp(1j * w) * I - A, L.Gw), 2) for w in ws]
    return max(float(np.max(g)), 1e-12)


def certify_rho(
    ctrl: Controller,
    plant: QuarterCar,
    rho: float,
    eps: float | None = None,
    Omega: np.ndarray | None = None,
    dt: float = 0.001,
    verbose: bool = False,
) -> RhoCert:
    """Minimize gamma for the loop at one constant rho (module docstring); re-checked."""
    return certify_common(ctrl, plant, [rho], eps, Omega, dt, verbose)[0]


def certify_common(
    ctrl: Controller,
    plant: QuarterCar,
    rhos: Sequence[float],
    eps: float | None = None,
    Omega: np.ndarray | None = None,
    dt: float = 0.001,
    verbose: bool = False,
) -> list[RhoCert]:
    """One storage function (P per mode) and one gamma for every rho in `rhos` (an
    S-procedure multiplier per transition and rho); each rho re-checked in SI."""
    import cvxpy as cp

    t0 = time.perf_counter()
    net = ctrl.network
    eps = float(ctrl.trigger.eps if eps is None else eps)
    Om = np.asarray(ctrl.trigger.Omega if Omega is None else Omega, dtype=float)
    N = round(net.h / dt)
    dm, dM = round(net.tau_m / dt), round(net.tau_M / dt)
    if abs(N * dt - net.h) > 1e-9 * net.h or abs(dm * dt - net.tau_m) > 1e-9 + 1e-9 * net.tau_m:
        raise InputError(f"step {dt} s must divide h and tau_m, tau_M")
    loops = [step_loop(ctrl, plant, r, dt) for r in rhos]
    modes, _ = automaton(N, dm, dM)
    nt, ny = loops[0].Ad.shape[0], loops[0].Xi.shape[0]
    dmax = max(d for _, d in modes)
    s = _scaling(loops[len(loops) // 2], dmax + 1)
    Oms = Om / np.trace(Om)
    # z in units of a gamma estimate (the peak gain of the loop with the sample applied at
    # once), so that the LMIs are O(1) and the imposed margins mean something
    g0 = max(_gain_estimate(L) for L in loops)

    def dim(d: int) -> int:
        return nt + ny * (d + 1)

    def S(d: int) -> np.ndarray:
        return np.diag(np.concatenate([s[: dim(d)], [1.0]]))

    P = {m: cp.Variable((dim(m[1]), dim(m[1])), symmetric=True) for m in modes}
    g2 = cp.Variable(nonneg=True)
    cons = [P[m] >> 1e-6 * np.eye(dim(m[1])) for m in modes]
    lams: list[list[tuple[Any, float]]] = []
    all_trs = []
    for L in loops:
        trs = transitions(L, N, dm, dM, eps, Oms)
        all_trs.append(trs)
        lams.append([])
        for tr in trs:
            na = dim(tr.a[1])
            Sa = S(tr.a[1])  # scaled coordinates: zeta = Sa zeta_s
            F = np.diag(1.0 / s[: dim(tr.b[1])]) @ tr.F @ Sa
            Z = tr.Z @ Sa / g0
            nin = na + 1
            E = np.zeros((na, nin))
            E[:, :na] = np.eye(na)
            W = np.zeros((nin, nin))
            W[na, na] = 1.0
            expr = F.T @ P[tr.b] @ F - E.T @ P[tr.a] @ E + Z.T @ Z - g2 * W
            if tr.q is not None:
                lam = cp.Variable(nonneg=True)
                qs = Sa @ tr.q @ Sa
                qn = max(np.abs(qs).max(), 1e-300)
                lams[-1].append((lam, qn))
                expr = expr + lam * (qs / qn)
            cons.append((expr + expr.T) / 2 << -1e-6 * np.eye(nin))
    prob = cp.Problem(cp.Minimize(g2), cons)
    el = lambda: time.perf_counter() - t0  # noqa: E731
    try:
        prob.solve(solver="CLARABEL", verbose=verbose)  # faer: ~5x qdldl here (measured)
    except cp.error.SolverError as e:  # pragma: no cover - solver failure is reported
        return [RhoCert(r, False, None, f"solver error: {e}", None, None, el()) for r in rhos]
    st = str(prob.status)
    if g2.value is None or st not in ("optimal", "optimal_inaccurate"):
        return [RhoCert(r, False, None, st, None, None, el()) for r in rhos]
    Pv = {
        m: g0**2
        * (np.diag(1 / s[: dim(m[1])]) @ np.asarray(P[m].value) @ np.diag(1 / s[: dim(m[1])]))
        for m in modes
    }
    gam = g0 * math.sqrt(float(g2.value))
    out = []
    for r, trs, lr in zip(rhos, all_trs, lams, strict=True):
        lv = [g0**2 * float(max(x.value, 0.0)) / qn for x, qn in lr]  # multiplies q in SI
        worst, minp = recheck(trs, Pv, lv, gam, modes)
        ok = worst < 0 and minp > 0
        out.append(RhoCert(float(r), ok, gam if ok else None, st, worst, minp, el(), Pv, lv))
    return out


def recheck(
    trs: Sequence[Transition],
    P: dict[Mode, np.ndarray],
    lam: Sequence[float],
    gamma: float,
    modes: Sequence[Mode],
) -> tuple[float, float]:
    """(worst LMI eigenvalue relative to its scale, smallest relative P eigenvalue) with
    the values fixed, from the SI matrices (numpy, independent of the solver)."""
    it = iter(lam)
    worst = -math.inf
    for tr in trs:
        na = P[tr.a].shape[0]
        nin = na + 1
        E = np.zeros((na, nin))
        E[:, :na] = np.eye(na)
        W = np.zeros((nin, nin))
        W[na, na] = gamma**2
        M = tr.F.T @ P[tr.b] @ tr.F - E.T @ P[tr.a] @ E + tr.Z.T @ tr.Z - W
        if tr.q is not None:
            M = M + next(it) * tr.q
        M = (M + M.T) / 2
        # relative to the diagonal scale of the terms (the SI data mix m, m/s^2, N states)
        d = np.sqrt(np.maximum(np.abs(np.diag(E.T @ P[tr.a] @ E + W)), 1e-300))
        worst = max(worst, float(np.linalg.eigvalsh(M / np.outer(d, d)).max()))
    minp = min(
        float(np.linalg.eigvalsh(P[m] / np.sqrt(np.outer(np.diag(P[m]), np.diag(P[m])))).min())
        for m in modes
    )
    return worst, minp


@dataclass
class SampledCert:
    """The sampled certificate over a rho grid, with a dense check between the points."""

    certified: bool
    scope: str
    gamma: float | None
    eps: float
    dt: float
    per_rho: list[RhoCert]
    dense_rho: int
    dense_worst: float | None
    dense_worst_rho: float | None
    modes: int
    transitions: int
    time_s: float
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": "sampled",
            "certified": self.certified,
            "scope": self.scope,
            "gamma": self.gamma,
            "eps": self.eps,
            "dt_s": self.dt,
            "rho": [r.rho for r in self.per_rho],
            "gamma_per_rho": [r.gamma for r in self.per_rho],
            "lmi_max_eig_per_rho": [r.max_eig for r in self.per_rho],
            "dense_rho": self.dense_rho,
            "dense_worst": self.dense_worst,
            "dense_worst_rho": self.dense_worst_rho,
            "modes": self.modes,
            "transitions": self.transitions,
            "time_s": self.time_s,
            "message": self.message,
        }


def _best_lambda(
    tr: Transition, P: dict[Mode, np.ndarray], gamma: float, lam0: float
) -> tuple[float, float]:
    """(lambda, max eig) minimizing the LMI's largest relative eigenvalue over lambda >= 0
    (convex in lambda) for fixed P, gamma: the multiplier at a rho between grid points."""
    from scipy.optimize import minimize_scalar

    def f(u: float) -> float:
        return recheck([tr], P, [math.exp(u)], gamma, [tr.a, tr.b])[0]

    c = math.log(max(lam0, 1e-300))
    r = minimize_scalar(f, bounds=(c - 8, c + 8), method="bounded", options={"xatol": 1e-3})
    return math.exp(float(r.x)), float(r.fun)


def dense_check(
    ctrl: Controller,
    plant: QuarterCar,
    grid: Sequence[RhoCert],
    rhos: Sequence[float],
    eps: float,
    dt: float,
) -> tuple[float, float | None]:
    """Worst relative LMI eigenvalue at `rhos` with the common storage function of `grid`
    fixed and each transition's multiplier interpolated between the neighbouring grid points
    (re-optimized in 1-D where that fails).  (worst, its rho)."""
    net = ctrl.network
    N, dm, dM = round(net.h / dt), round(net.tau_m / dt), round(net.tau_M / dt)
    modes, _ = automaton(N, dm, dM)
    Om = np.asarray(ctrl.trigger.Omega, dtype=float)
    Om = Om / np.trace(Om)
    gr = [c.rho for c in grid]
    P = grid[0].P
    gamma = max(c.gamma for c in grid if c.gamma is not None)
    worst, wr = -math.inf, None
    for r in rhos:
        j = min(int(np.searchsorted(gr, r, side="right")), len(gr) - 1)
        i = max(j - 1, 0)
        a = 0.0 if gr[j] == gr[i] else (float(r) - gr[i]) / (gr[j] - gr[i])
        lam = [(1 - a) * x + a * y for x, y in zip(grid[i].lam, grid[j].lam, strict=True)]
        trs = transitions(step_loop(ctrl, plant, float(r), dt), N, dm, dM, eps, Om)
        it = iter(lam)
        for tr in trs:
            lt = [next(it)] if tr.q is not None else []
            w = recheck([tr], P, lt, gamma, modes)[0]
            if w >= 0 and tr.q is not None:
                _, w = _best_lambda(tr, P, gamma, lt[0])
            if w > worst:
                worst, wr = w, float(r)
    return worst, wr


def certify_sampled(
    ctrl: Controller,
    plant: QuarterCar | None = None,
    rho_grid: int | Sequence[float] = 5,
    eps: float | None = None,
    dense: int = 41,
    dt: float = 0.001,
    progress: Callable[[str], None] | None = None,
    refine: int = 2,
) -> SampledCert:
    """The sampled certificate with one storage function for every rho of the grid
    (vertices included), then the dense check between the grid points (`dense_check`);
    where that fails, the worst rho joins the grid and the solve is repeated (`refine`
    times at most)."""
    plant = plant or QuarterCar()
    say = progress or (lambda m: None)
    t0 = time.perf_counter()
    lo, hi = ctrl.rho_bounds
    if isinstance(rho_grid, int):
        if rho_grid < 2:
            raise InputError("the rho grid needs at least the two vertices")
        rhos = [float(r) for r in np.linspace(lo, hi, rho_grid)]
    else:
        rhos = sorted({float(r) for r in rho_grid} | {lo, hi})
    e = float(ctrl.trigger.eps if eps is None else eps)
    if not (math.isfinite(e) and e >= 0):
        raise InputError(f"eps must be >= 0, got {e}")
    net = ctrl.network
    N, dm, dM = round(net.h / dt), round(net.tau_m / dt), round(net.tau_M / dt)
    modes, trans = automaton(N, dm, dM)
    for attempt in range(refine + 1):
        out = _attempt(ctrl, plant, rhos, e, dense, dt, say, t0, modes, trans)
        if out.certified and out.scope.startswith("interval") or not out.certified:
            return out
        if attempt < refine and out.dense_worst_rho is not None:
            rhos = sorted(set(rhos) | {out.dense_worst_rho})
    return out


def _attempt(
    ctrl: Controller,
    plant: QuarterCar,
    rhos: list[float],
    e: float,
    dense: int,
    dt: float,
    say: Callable[[str], None],
    t0: float,
    modes: list[Mode],
    trans: list[tuple[Mode, Mode]],
) -> SampledCert:
    lo, hi = ctrl.rho_bounds
    say(
        f"  sampled certificate: dt {dt * 1e3:g} ms, {len(modes)} modes, {len(trans)} "
        f"transitions per rho, rho grid {[round(r, 4) for r in rhos]} (one solve)"
    )
    res = certify_common(ctrl, plant, rhos, e, None, dt)
    for c in res:
        say(
            f"  rho {c.rho:.4g}: "
            + (f"gamma {c.gamma:.4f}" if c.certified else f"not certified ({c.status})")
            + (f", worst LMI eig {c.max_eig:.2e}" if c.max_eig is not None else "")
        )
    say(f"  solved in {time.perf_counter() - t0:.1f} s")

    def done(
        ok: bool, scope: str, gam: float | None, dw: float | None, dr: float | None, msg: str
    ) -> SampledCert:
        return SampledCert(
            ok,
            scope,
            gam,
            e,
            dt,
            res,
            dense,
            dw,
            dr,
            len(modes),
            len(trans),
            time.perf_counter() - t0,
            msg,
        )

    bad = [c for c in res if not c.certified]
    if bad:
        return done(
            False,
            "not certified",
            None,
            None,
            None,
            f"no common certificate on the grid (rho = {bad[0].rho:.6g}: {bad[0].status})",
        )
    gam = max(c.gamma for c in res if c.gamma is not None)
    if dense <= 0:
        return done(True, "grid points only", gam, None, None, "no dense check")
    worst, wr = dense_check(ctrl, plant, res, [float(r) for r in np.linspace(lo, hi, dense)], e, dt)
    say(f"  dense check at {dense} rho: worst LMI eig {worst:.2e} at rho = {wr:.4g}")
    if worst < 0:
        return done(
            True,
            f"interval (common certificate, grid {len(rhos)} + dense check {dense})",
            gam,
            worst,
            wr,
            "",
        )
    return done(
        True,
        "grid points only",
        gam,
        worst,
        wr,
        f"dense check fails at rho = {wr:.4g} (max eig {worst:.2e})",
    )
