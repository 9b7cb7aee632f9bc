"""The certificate of the loop as it runs: fixed step, sampling, in-order delays, trigger.

The offline simulator and the actuator ECU run the closed loop at a fixed step dt
(1 ms): plant and DOFC discretized exactly for inputs held over the step
(`model.plant.discretize_plant`, `control.dofc.discretize`, the DOFC blended by
the weights of rho), the sensor samples every N = h/dt steps, a released sample
reaches the actuator at a step in [dm, dM] = [tau_m, tau_M]/dt after it was
taken, in order, and is applied from that step on.  That is a switched linear
system on a finite automaton, certified here without the continuous-time
delay bounds (Jensen, Wirtinger) of `design/certify/certificate.py`:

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
point's certificate is checked densely (a sampled check, as `design/certify/certificate.py`
says of its own).  Road input: the simulator interpolates w linearly inside a
step (FOH); here w is held (ZOH), an O(dt) difference in the input class only.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from can_hil.control.controller import Controller
from can_hil.control.dofc import discretize
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar, discretize_plant

Mode = tuple[int, int]
PMAX = 1e3  # bound of the storage matrices in the margin problem (scaled coordinates)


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
    dd = discretize(ctrl, dt)
    K, Df = dd.blend(rho)
    return assemble(ctrl, plant, K, rho * Df, dt, rho)


def assemble(
    ctrl: Controller, plant: QuarterCar, K: np.ndarray, f: np.ndarray, dt: float, rho: float
) -> StepLoop:
    """The step of plant + DOFC with discretized DOFC matrices K (nc, 2 nc + ny) and the
    applied force uf = f xc (f: (nc,), N per unit controller state; rho Df(rho) as run)."""
    dp = discretize_plant(plant, dt)
    nc = ctrl.nc
    if np.abs(K[:, nc : 2 * nc]).max() > 0:
        raise InputError(
            "the sampled certificate needs Bf = 0 (a DOFC that does not feed back its own "
            "delayed state); use --method wirtinger for this controller"
        )
    n = dp.Phi.shape[0]
    Ad = np.block([[dp.Phi, np.outer(dp.Gu, f)], [np.zeros((nc, n)), K[:, :nc]]])
    Bv = np.vstack([np.zeros((n, K.shape[1] - 2 * nc)), K[:, 2 * nc :]])
    Gw = np.concatenate([dp.Gw0 + dp.Gw1, np.zeros(nc)])[:, None]
    Xi = np.hstack([dp.C1, np.outer(dp.D1, f)])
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
    gamma_solver: float | None = None  # what the solver returned, before the re-check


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
    """Minimize gamma for the loop at one constant rho (module docstring); re-checked.
    If the solver's point fails the re-check (an inaccurate solve), the margin is maximized
    at 1.1, 1.5 and 2 times the gamma it returned, and the first that re-checks is kept."""
    c = certify_common(ctrl, plant, [rho], eps, Omega, dt, verbose)[0]
    t = c.time_s
    if c.certified or c.gamma_solver is None:
        return c
    for f in (1.1, 1.5, 2.0):
        c2 = certify_common(ctrl, plant, [rho], eps, Omega, dt, verbose, gamma=f * c.gamma_solver)[
            0
        ]
        t += c2.time_s
        if c2.certified:
            c2.status = f"{c.status}; margin at {f:g} x gamma"
            c2.time_s = t
            return c2
    c.time_s = t
    return c


def certify_common(
    ctrl: Controller,
    plant: QuarterCar,
    rhos: Sequence[float],
    eps: float | None = None,
    Omega: np.ndarray | None = None,
    dt: float = 0.001,
    verbose: bool = False,
    gamma: float | None = None,
    affine: bool = False,
) -> list[RhoCert]:
    """One storage function (P per mode) and one gamma for every rho in `rhos` (an
    S-procedure multiplier per transition and rho); each rho re-checked in SI.

    gamma None: minimize gamma.  gamma given: maximize the margin t of every LMI at that
    gamma with t I <= P <= PMAX I in the scaled coordinates (compact, better conditioned;
    PMAX = 1 is too tight: rho = 0.6 of comfort-sampled-r4 fails with it, certifies with
    1e3).
    affine: P = P0 + (rho - rho_c) P1 per mode (rho_c the points' mean) instead of one P:
    a rho-dependent storage function, exact for frozen rho; `dense_check` evaluates it at
    the rho it checks."""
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

    Tinv = {d: np.diag(1.0 / s[: dim(d)]) for d in {m[1] for m in modes}}

    def S(d: int) -> np.ndarray:  # [zeta; w] = S [zeta_s; w]: diagonal, data-only scaling
        return np.diag(np.concatenate([s[: dim(d)], [1.0]]))

    P0 = {m: cp.Variable((dim(m[1]), dim(m[1])), symmetric=True) for m in modes}
    P1 = {m: cp.Variable((dim(m[1]), dim(m[1])), symmetric=True) for m in modes} if affine else {}
    rc = float(np.mean(rhos))

    def Pat(r: float) -> dict[Mode, Any]:
        return {m: P0[m] + (r - rc) * P1[m] for m in modes} if affine else P0

    cons = []
    if gamma is None:
        g2: Any = cp.Variable(nonneg=True)
        tm: Any = 1e-6
    else:
        g2 = (gamma / g0) ** 2
        tm = cp.Variable()
    for r in rhos if affine else rhos[:1]:
        Pr = Pat(r)
        cons += [Pr[m] >> tm * np.eye(dim(m[1])) for m in modes]
        if gamma is not None:
            cons += [Pr[m] << PMAX * np.eye(dim(m[1])) for m in modes]
    lams: list[list[tuple[Any, float]]] = []
    all_trs = []
    for r, L in zip(rhos, loops, strict=True):
        P = Pat(r)
        trs = transitions(L, N, dm, dM, eps, Oms)
        all_trs.append(trs)
        lams.append([])
        for tr in trs:
            na = dim(tr.a[1])
            Sa = S(tr.a[1])  # scaled coordinates: zeta = Sa zeta_s
            F = Tinv[tr.b[1]] @ tr.F @ Sa
            Z = tr.Z @ Sa / g0
            nin = na + 1
            E = np.zeros((na, nin))
            E[:, :na] = np.eye(na)
            W = np.zeros((nin, nin))
            W[na, na] = 1.0
            expr = F.T @ P[tr.b] @ F - E.T @ P[tr.a] @ E + Z.T @ Z - g2 * W
            if tr.q is not None:
                lam = cp.Variable(nonneg=True)
                qs = Sa.T @ tr.q @ Sa
                qn = max(np.abs(qs).max(), 1e-300)
                lams[-1].append((lam, qn))
                expr = expr + lam * (qs / qn)
            cons.append((expr + expr.T) / 2 << -tm * np.eye(nin))
    prob = cp.Problem(cp.Minimize(g2) if gamma is None else cp.Maximize(tm), cons)
    el = lambda: time.perf_counter() - t0  # noqa: E731
    try:
        with warnings.catch_warnings():  # "inaccurate": the numpy re-check decides, not the status
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver="CLARABEL", verbose=verbose)  # faer: ~5x qdldl here (measured)
    except cp.error.SolverError as e:  # pragma: no cover - solver failure is reported
        return [RhoCert(r, False, None, f"solver error: {e}", None, None, el()) for r in rhos]
    st = str(prob.status)
    if st not in ("optimal", "optimal_inaccurate") or any(P0[m].value is None for m in modes):
        return [RhoCert(r, False, None, st, None, None, el()) for r in rhos]

    def si(V: Any, m: Mode) -> np.ndarray:
        return g0**2 * (Tinv[m[1]].T @ np.asarray(V.value) @ Tinv[m[1]])

    Pv = {m: si(P0[m], m) for m in modes}
    Pv1 = {m: si(P1[m], m) for m in modes} if affine else {}
    gam = g0 * math.sqrt(float(g2.value if gamma is None else g2))
    out = []
    for r, trs, lr in zip(rhos, all_trs, lams, strict=True):
        lv = [g0**2 * float(max(x.value, 0.0)) / qn for x, qn in lr]  # multiplies q in SI
        Pr = {m: Pv[m] + (r - rc) * Pv1[m] for m in modes} if affine else Pv
        worst, minp = recheck(trs, Pr, lv, gam, modes)
        ok = worst < 0 and minp > 0
        out.append(RhoCert(float(r), ok, gam if ok else None, st, worst, minp, el(), Pr, lv, gam))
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
        worst = max(worst, rel_max_eig(M, d))
    return worst, min(rel_min_eig(P[m]) for m in modes)


def rel_max_eig(M: np.ndarray, d: np.ndarray) -> float:
    """Largest eigenvalue of M scaled by the diagonal d (d_i d_j); +inf if not finite."""
    X = M / np.outer(d, d)
    return float(np.linalg.eigvalsh(X).max()) if np.all(np.isfinite(X)) else math.inf


def rel_min_eig(P: np.ndarray) -> float:
    """Smallest eigenvalue of P relative to its diagonal (> 0 iff P > 0); -inf when the
    solver's matrix has a non-positive or non-finite diagonal (not positive definite)."""
    d = np.diag(P)
    if not (np.all(np.isfinite(P)) and np.all(d > 0)):
        return -math.inf
    return float(np.linalg.eigvalsh(P / np.sqrt(np.outer(d, d))).min())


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
    pieces: list[dict[str, Any]] = field(default_factory=list)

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
            "pieces": self.pieces,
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
    gamma = max(c.gamma for c in grid if c.gamma is not None)
    worst, wr = -math.inf, None
    for r in rhos:
        j = min(int(np.searchsorted(gr, r, side="right")), len(gr) - 1)
        i = max(j - 1, 0)
        a = 0.0 if gr[j] == gr[i] else (float(r) - gr[i]) / (gr[j] - gr[i])
        lam = [(1 - a) * x + a * y for x, y in zip(grid[i].lam, grid[j].lam, strict=True)]
        P = {m: (1 - a) * grid[i].P[m] + a * grid[j].P[m] for m in modes}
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
    dense: int = 11,
    dt: float = 0.001,
    progress: Callable[[str], None] | None = None,
    refine: int = 2,
    gamma: float | None = None,
    pieces: bool = False,
) -> SampledCert:
    """The sampled certificate over [rho_min, rho_max] in pieces: the grid's neighbouring
    points bound each piece; one storage function is solved for both ends of a piece and
    checked at `dense` rho inside it (`dense_check`).  A piece that fails either is split
    in two (at most `refine` times along any path).  Every constant rho of the range is
    then covered by a certificate solved at its piece's ends and checked densely between.
    gamma None: each piece minimizes gamma; a number: each piece maximizes its margin at
    that gamma (`certify_common`; robust on long steps where the minimum is ill-posed).

    pieces False (default): only the grid, each rho on its own (minimum gamma), scope
    "grid points only": a certificate for each of those constant rho, none between."""
    plant = plant or QuarterCar()
    say = progress or (lambda m: None)
    t0 = time.perf_counter()
    rhos = _rho_grid(ctrl, rho_grid)
    e = float(ctrl.trigger.eps if eps is None else eps)
    if not (math.isfinite(e) and e >= 0):
        raise InputError(f"eps must be >= 0, got {e}")
    net = ctrl.network
    N, dm, dM = round(net.h / dt), round(net.tau_m / dt), round(net.tau_M / dt)
    modes, trans = automaton(N, dm, dM)
    say(
        f"  sampled certificate: dt {dt * 1e3:g} ms, {len(modes)} modes, {len(trans)} "
        f"transitions per rho; rho {[round(r, 4) for r in rhos]}"
        + (f", pieces between them, dense {dense} per piece" if pieces else ", each on its own")
    )

    def result(
        ok: bool,
        scope: str,
        gam: float | None,
        certs: list[RhoCert],
        dense_n: int,
        worst: float | None,
        wr: float | None,
        msg: str,
        done_p: list[dict[str, Any]] | None = None,
    ) -> SampledCert:
        return SampledCert(ok, scope, gam, e, dt, certs, dense_n, worst, wr, len(modes),
                           len(trans), time.perf_counter() - t0, msg, done_p or [])  # fmt: skip

    if not pieces:
        return _each_on_its_own(ctrl, plant, rhos, e, dt, say, result)
    return _in_pieces(ctrl, plant, rhos, e, dt, dense, refine, gamma, say, result)


def _rho_grid(ctrl: Controller, rho_grid: int | Sequence[float]) -> list[float]:
    """The grid of certify_sampled: n equally spaced rho over the controller's bounds, or
    the given values with both bounds added."""
    lo, hi = ctrl.rho_bounds
    if isinstance(rho_grid, int):
        if rho_grid < 2:
            raise InputError("the rho grid needs at least the two vertices")
        return [float(r) for r in np.linspace(lo, hi, rho_grid)]
    return sorted({float(r) for r in rho_grid} | {lo, hi})


def _each_on_its_own(
    ctrl: Controller,
    plant: QuarterCar,
    rhos: list[float],
    e: float,
    dt: float,
    say: Callable[[str], None],
    result: Callable[..., SampledCert],
) -> SampledCert:
    """Every grid rho certified on its own (minimum gamma): scope "grid points only"."""
    res = []
    for i, r in enumerate(rhos):
        c = certify_rho(ctrl, plant, r, e, None, dt)
        res.append(c)
        say(
            f"  rho {r:.4g} ({i + 1}/{len(rhos)}): "
            + (f"gamma {c.gamma:.4f}" if c.certified else f"not certified ({c.status})")
            + ("" if c.max_eig is None else f", worst LMI eig {c.max_eig:.2e}")
            + f" ({c.time_s:.0f} s)"
        )
        if not c.certified:
            return result(False, "not certified", None, res, 0, None, None,
                          f"no certificate at rho = {r:.6g} ({c.status})")  # fmt: skip
    gam = max(c.gamma for c in res if c.gamma is not None)
    scope = f"grid points only ({len(rhos)} constant rho, none between)"
    return result(True, scope, gam, res, 0, None, None, "")


def _in_pieces(
    ctrl: Controller,
    plant: QuarterCar,
    rhos: list[float],
    e: float,
    dt: float,
    dense: int,
    refine: int,
    gamma: float | None,
    say: Callable[[str], None],
    result: Callable[..., SampledCert],
) -> SampledCert:
    """The range in pieces between the grid points, a piece that fails split in two (at
    most `refine` times along any path); scope "interval (piecewise ...)"."""
    todo = [(rhos[i], rhos[i + 1], 0) for i in range(len(rhos) - 1)]
    done: list[RhoCert] = []
    done_pieces: list[dict[str, Any]] = []
    while todo:
        a, b, depth = todo.pop(0)
        ts = time.perf_counter()
        res = certify_common(
            ctrl, plant, [a, 0.5 * (a + b), b], e, None, dt, gamma=gamma, affine=True
        )
        ok = all(c.certified for c in res)
        worst, wr = (None, None)
        if ok and dense > 0:
            worst, wr = dense_check(
                ctrl, plant, res, [float(r) for r in np.linspace(a, b, dense + 2)[1:-1]], e, dt
            )
        good = ok and (worst is None or worst < 0)
        say(
            f"  piece [{a:.4g}, {b:.4g}]: "
            + (f"gamma {res[0].gamma:.4f}" if ok else f"no common certificate ({res[0].status})")
            + ("" if worst is None else f", dense worst {worst:.2e} at rho {wr:.4g}")
            + f" ({time.perf_counter() - ts:.0f} s)"
        )
        if good:
            done += res
            done_pieces.append({"rho": [a, b], "gamma": res[0].gamma, "dense_worst": worst})
            continue
        if depth < refine:
            m = 0.5 * (a + b)
            todo[:0] = [(a, m, depth + 1), (m, b, depth + 1)]
            continue
        msg = (
            f"no certificate on [{a:.6g}, {b:.6g}] ({res[0].status})"
            if not ok
            else f"dense check fails at rho = {wr:.4g} (max eig {worst:.2e})"
        )
        return result(False, "not certified", None, done + res, dense, worst, wr, msg, done_pieces)
    gam = max(p["gamma"] for p in done_pieces)
    dw = [p["dense_worst"] for p in done_pieces if p["dense_worst"] is not None]
    scope = (
        f"interval (piecewise: {len(done_pieces)} pieces, each a storage function affine in rho "
        f"solved at its ends and middle + dense check {dense} inside)"
    )
    return result(True, scope, gam, done, dense, max(dw) if dw else None, None, "", done_pieces)
