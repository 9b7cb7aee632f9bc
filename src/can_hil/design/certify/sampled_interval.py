"""The sampled certificate over the whole fault range in one solve, exact between grid points.

`design.certify.sampled` certifies the loop as it runs (1 ms steps, sampling, in-order delays,
the trigger's two branches) at one constant rho.  Here the same automaton is certified
for every rho in [rho_min, rho_max] at once, when the controller is *gain-scheduled*:
its vertices share Af, Bf (= 0) and Cf and their Df are parallel (Df_j = s_j D; the
comfort designs: Df(rho_j) = Cr (a + b rho_j), docs/comfort.md section 3).  Then the
applied force is uf = rho Df(rho) xc = g(rho) D xc with the scalar

    g(rho) = rho s(rho),   s(rho) = sum_j w_j(rho) s_j   (D = Df at rho_max: g(rho_max) = rho_max)

and every step matrix of the loop is affine in g (the new sample y = Xi theta+ too: the
g-part of Xi multiplies the controller state, which does not depend on g).  g is
quadratic in rho, so the fault range maps onto an interval [g_lo, g_hi] (its ends, or
the vertex of the parabola) and ONE storage function (P per automaton mode, the same for
every g) whose step inequality holds for every g in [g_lo, g_hi] certifies every rho in
the range -- constant, or varying in time at any rate, because V decreases along each
step whatever g that step has.

With P and the multipliers fixed, each transition's LMI is a polynomial in g,
M(g) = M0 + g M1 + g^2 M2:

* hold and release branches: M2 = F1' P F1 + Z1' Z1 (+ lam R1' Om R1) >= 0, so g -> x' M(g) x
  is convex for every x and M(g_lo) < 0, M(g_hi) < 0 imply M(g) < 0 on the interval;
* keep branch: M2 may be indefinite (the trigger's term -lam R' Om R is concave in g);
  the S-procedure on (g - g_lo)(g_hi - g) >= 0 with a matrix multiplier S >= 0 and a
  skew G (lossless for one parameter):
  X = [[M0 - g_lo g_hi S, M1/2 + (g_lo + g_hi)/2 S + G], [., M2 - S]] < 0 gives
  M(g) = [I; g I]' X [I; g I] - (g - g_lo)(g_hi - g) S < 0 for every g in the interval.

So the proof is the LMIs at two values of g, not a sampled check.  It is re-checked in SI
with numpy (the same matrices, eigenvalues) and, beyond the proof, with
`sampled.recheck` on the simulator's own blended step at `n_dense` values of rho.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from can_hil.control.controller import Controller
from can_hil.control.dofc import discretize
from can_hil.control.schedule import Schedule, schedule
from can_hil.design.certify.sampled import (
    PMAX,
    Mode,
    Transition,
    _gain_estimate,
    _scaling,
    assemble,
    automaton,
    recheck,
    rel_max_eig,
    rel_min_eig,
    step_loop,
    transitions,
)
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar


def step_loop_g(ctrl: Controller, plant: QuarterCar, sch: Schedule, g: float, dt: float):
    """The step of the loop whose applied force is uf = g D xc (`sampled.assemble`)."""
    K = discretize(ctrl, dt).K[0]  # shared by the vertices (schedule() checked it)
    return assemble(ctrl, plant, K, g * sch.D, dt, float("nan"))


@dataclass
class IntervalCert:
    """The sampled certificate over the whole fault range (one storage function)."""

    certified: bool
    scope: str
    gamma: float | None
    eps: float
    dt: float
    rho_bounds: tuple[float, float]
    g_range: tuple[float, float]
    g_rho: tuple[float, float]
    max_eig: float | None  # worst re-checked proof LMI eigenvalue (relative), < 0 required
    min_P: float | None
    dense_rho: int
    dense_worst: float | None  # worst relative LMI eigenvalue on the simulator's step
    dense_worst_rho: float | None
    modes: int
    transitions: int
    lifted: int  # keep transitions that needed the S-procedure
    status: str
    time_s: float
    message: str = ""
    pieces: list[dict[str, Any]] = field(default_factory=list)
    parts: list[IntervalCert] = field(default_factory=list, repr=False)  # one per gain piece
    P: dict[Mode, np.ndarray] = field(default_factory=dict, repr=False)
    lam: list[float] = field(default_factory=list, repr=False)

    def part_for(self, rho: float, sch: Schedule) -> IntervalCert:
        """The piece whose storage function certifies this constant rho."""
        g = sch.g(rho)
        for c in self.parts:
            if c.g_range[0] - 1e-12 <= g <= c.g_range[1] + 1e-12:
                return c
        raise ValueError(f"rho {rho} (gain {g}) is in no certified piece")

    def piece_dict(self) -> dict[str, Any]:
        return {
            "g_range": list(self.g_range),
            "lmi_max_eig": self.max_eig,
            "dense_rho": self.dense_rho,
            "dense_worst": self.dense_worst,
            "time_s": self.time_s,
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": "sampled",
            "certified": self.certified,
            "scope": self.scope,
            "gamma": self.gamma,
            "eps": self.eps,
            "dt_s": self.dt,
            "rho_bounds": list(self.rho_bounds),
            "g_range": list(self.g_range),
            "g_extreme_rho": list(self.g_rho),
            "lmi_max_eig": self.max_eig,
            "min_P_eig": self.min_P,
            "dense_rho": self.dense_rho,
            "dense_worst": self.dense_worst,
            "dense_worst_rho": self.dense_worst_rho,
            "modes": self.modes,
            "transitions": self.transitions,
            "lifted_transitions": self.lifted,
            "status": self.status,
            "time_s": self.time_s,
            "message": self.message,
            "pieces": self.pieces,
        }


@dataclass(frozen=True)
class _Poly:
    """One transition as polynomials in g: F = F0 + g F1, Z = Z0 + g Z1, q = q0 + g q1 + g^2 q2."""

    tr: Transition  # at g = 0 (modes, branch)
    F: tuple[np.ndarray, np.ndarray]
    Z: tuple[np.ndarray, np.ndarray]
    q: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    convex: bool  # q2 >= 0 (or no q): the ends of [g_lo, g_hi] suffice


def _polys(ctrl, plant, sch, dt, N, dm, dM, eps, Om) -> list[_Poly]:
    t = {g: transitions(step_loop_g(ctrl, plant, sch, g, dt), N, dm, dM, eps, Om)
         for g in (-1.0, 0.0, 1.0)}  # fmt: skip
    out = []
    for tm, t0, t1 in zip(t[-1.0], t[0.0], t[1.0], strict=True):
        F1, Z1 = t1.F - t0.F, t1.Z - t0.Z
        # affine in g: the third point must agree (a check of the argument, not decoration)
        tol = 1e-9 * max(np.abs(t0.F).max(), np.abs(t0.Z).max(), 1.0)
        if np.abs(tm.F - (t0.F - F1)).max() > tol or np.abs(tm.Z - (t0.Z - Z1)).max() > tol:
            raise RuntimeError("the step is not affine in the scheduled gain")  # pragma: no cover
        q = None
        convex = True
        if t0.q is not None:
            assert t1.q is not None and tm.q is not None
            q2 = (t1.q + tm.q) / 2 - t0.q
            q = (t0.q, (t1.q - tm.q) / 2, q2)
            sc = max(np.abs(q2).max(), 1e-300)
            convex = float(np.linalg.eigvalsh(q2 / sc).min()) >= -1e-12
        out.append(_Poly(t0, (t0.F, F1), (t0.Z, Z1), q, convex))
    return out


def _lmi_si(
    p: _Poly, P: dict[Mode, np.ndarray], lam: float, gamma: float, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """(M(g), relative scale d) in SI."""
    tr = p.tr
    na = P[tr.a].shape[0]
    nin = na + 1
    E = np.zeros((na, nin))
    E[:, :na] = np.eye(na)
    W = np.zeros((nin, nin))
    W[na, na] = gamma**2
    F = p.F[0] + g * p.F[1]
    Z = p.Z[0] + g * p.Z[1]
    M = F.T @ P[tr.b] @ F - E.T @ P[tr.a] @ E + Z.T @ Z - W
    if p.q is not None:
        M = M + lam * (p.q[0] + g * p.q[1] + g * g * p.q[2])
    d = np.sqrt(np.maximum(np.abs(np.diag(E.T @ P[tr.a] @ E + W)), 1e-300))
    return (M + M.T) / 2, d


def _lifted_si(p, P, lam, gamma, S, G, glo, ghi) -> tuple[np.ndarray, np.ndarray]:
    """The S-procedure matrix X (2 nin) in SI and its relative scale (S >= 0, G skew)."""
    M0, d = _lmi_si(p, P, lam, gamma, 0.0)
    Mp, _ = _lmi_si(p, P, lam, gamma, 1.0)
    Mm, _ = _lmi_si(p, P, lam, gamma, -1.0)
    M1, M2 = (Mp - Mm) / 2, (Mp + Mm) / 2 - M0
    X = np.block([[M0 - glo * ghi * S, M1 / 2 + (glo + ghi) / 2 * S + G],
                  [M1 / 2 + (glo + ghi) / 2 * S - G, M2 - S]])  # fmt: skip
    return (X + X.T) / 2, np.concatenate([d, d])


def certify_interval(
    ctrl: Controller,
    gamma: float,
    plant: QuarterCar | None = None,
    dt: float = 0.001,
    n_dense: int = 201,
    refine: int = 5,
    pieces: int = 1,
    progress: Callable[[str], None] | None = None,
    verbose: bool = False,
) -> IntervalCert:
    """Certify `gamma` for every rho in the controller's range (module docstring): one
    storage function for the whole gain range [g_lo, g_hi] if one exists, else the range
    is halved (at most `refine` times along any path) and each piece gets its own (start
    with `pieces` equal pieces of the gain range to skip attempts known to fail); the
    margin of every LMI is maximized at `gamma` ((m/s^2|m)/(m/s)).  With one piece the
    certificate also holds for rho varying in time at any rate; with several, for every
    constant rho (and for rho varying inside the rho set of one piece).
    Raises InputError for a controller that is not gain-scheduled (see `schedule`)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    plant = plant or QuarterCar()
    if not (math.isfinite(gamma) and gamma > 0):
        raise InputError(f"gamma must be a positive number, got {gamma}")
    sch = schedule(ctrl)
    if sch is None:
        raise InputError(
            "the interval sampled certificate needs a gain-scheduled DOFC (vertices sharing "
            "Af, Bf = 0 and Cf, with parallel Df); certify it on a rho grid instead"
        )
    net = ctrl.network
    N, dm, dM = round(net.h / dt), round(net.tau_m / dt), round(net.tau_M / dt)
    if abs(N * dt - net.h) > 1e-9 * net.h or abs(dm * dt - net.tau_m) > 1e-9 + 1e-9 * net.tau_m:
        raise InputError(f"step {dt} s must divide h and tau_m, tau_M")
    eps = float(ctrl.trigger.eps)
    Om = np.asarray(ctrl.trigger.Omega, float)
    Om = Om / np.trace(Om)
    glo, ghi, rlo, rhi = sch.g_range()
    modes, trans = automaton(N, dm, dM)
    step_loop(ctrl, plant, sch.rho_bounds[0], dt)  # refuses Bf != 0 in one line
    polys = _polys(ctrl, plant, sch, dt, N, dm, dM, eps, Om)
    nlift = sum(not p.convex for p in polys)
    say(
        f"  sampled interval certificate at gamma {gamma:g}: dt {dt * 1e3:g} ms, {len(modes)} "
        f"modes, {len(trans)} transitions ({nlift} with the S-procedure), rho in "
        f"[{sch.rho_bounds[0]:g}, {sch.rho_bounds[1]:g}] -> gain g in [{glo:.4f}, {ghi:.4f}] "
        f"(at rho {rlo:.4g}, {rhi:.4g})"
    )
    rho_dense = np.linspace(*sch.rho_bounds, n_dense) if n_dense > 0 else np.zeros(0)
    if not (isinstance(pieces, int) and 1 <= pieces <= 64):
        raise InputError(f"pieces must be an integer in [1, 64], got {pieces}")
    edges = np.linspace(glo, ghi, pieces + 1)
    todo = [(float(edges[i]), float(edges[i + 1]), 0) for i in range(pieces)]
    done: list[IntervalCert] = []
    while todo:
        a, b, depth = todo.pop(0)
        ts = time.perf_counter()
        inside = [float(r) for r in rho_dense if a - 1e-12 <= sch.g(float(r)) <= b + 1e-12]
        c = _solve(ctrl, plant, sch, polys, modes, trans, eps, dt, N, dm, dM, a, b,
                   gamma, inside, verbose, cp)  # fmt: skip
        c.time_s = time.perf_counter() - ts
        say(f"  piece g in [{a:.4f}, {b:.4f}]: " + _line(c))
        if c.certified:
            done.append(c)
            continue
        if depth < refine and c.status.startswith("optimal"):
            m = 0.5 * (a + b)
            todo[:0] = [(a, m, depth + 1), (m, b, depth + 1)]
            continue
        c.message = f"no certificate for g in [{a:.6g}, {b:.6g}]: {c.message or c.status}"
        c.time_s = time.perf_counter() - t0
        return c
    return _combine(done, sch, time.perf_counter() - t0)


def _combine(done: list[IntervalCert], sch: Schedule, t: float) -> IntervalCert:
    """The certificate of the whole range from its pieces (sorted by g)."""
    done.sort(key=lambda c: c.g_range[0])
    lo, hi = sch.rho_bounds
    n = len(done)
    scope = (
        f"interval [{lo:g}, {hi:g}] (exact: one storage function for every gain g in "
        f"[{done[0].g_range[0]:.4f}, {done[-1].g_range[1]:.4f}]; constant rho or varying in time)"
        if n == 1
        else f"interval [{lo:g}, {hi:g}] (exact, every constant rho: {n} storage functions, "
        f"one per gain piece)"
    )
    dw = [c.dense_worst for c in done if c.dense_worst is not None]
    first = done[0]
    return IntervalCert(
        certified=True, scope=scope, gamma=first.gamma, eps=first.eps, dt=first.dt,
        rho_bounds=sch.rho_bounds, g_range=(done[0].g_range[0], done[-1].g_range[1]),
        g_rho=first.g_rho, max_eig=max(c.max_eig for c in done if c.max_eig is not None),
        min_P=min(c.min_P for c in done if c.min_P is not None),
        dense_rho=sum(c.dense_rho for c in done), dense_worst=max(dw) if dw else None,
        dense_worst_rho=None, modes=first.modes, transitions=first.transitions,
        lifted=first.lifted, status="optimal", time_s=t,
        pieces=[c.piece_dict() for c in done],
        parts=done,
    )  # fmt: skip


def _line(c: IntervalCert) -> str:
    if c.max_eig is None:
        return f"  solve: {c.status} ({c.time_s:.0f} s)"
    return (
        f"  solve: {c.status}"
        + (f", gamma {c.gamma:.4f}" if c.gamma is not None else "")
        + f", proof LMI worst eig {c.max_eig:.2e}, "
        + (
            f"dense worst {c.dense_worst:.2e} at rho {c.dense_worst_rho:.4g}, "
            if c.dense_worst is not None
            else ""
        )  # fmt: skip
        + ("CERTIFIED" if c.certified else "not certified")
        + f" ({c.time_s:.0f} s)"
    )


def _expr(Fs, Zs, Pa, Pb, E, W, g2, lam, qs, g: float) -> Any:
    """The cvxpy LMI expression of one transition at gain g (scaled coordinates)."""
    F = Fs[0] + g * Fs[1]
    Z = Zs[0] + g * Zs[1]
    ex = F.T @ Pb @ F - E.T @ Pa @ E + Z.T @ Z - g2 * W
    if lam is not None:
        ex = ex + lam * (qs[0] + g * qs[1] + g * g * qs[2])
    return (ex + ex.T) / 2


def _solve(ctrl, plant, sch, polys, modes, trans, eps, dt, N, dm, dM, glo, ghi, gamma,
           rho_dense, verbose, cp) -> IntervalCert:  # fmt: skip
    """One storage function for every g in [glo, ghi], margin maximized at gamma."""
    t0 = time.perf_counter()
    Lmid = step_loop_g(ctrl, plant, sch, 0.5 * (glo + ghi), dt)
    nt, ny = Lmid.Ad.shape[0], Lmid.Xi.shape[0]
    dmax = max(d for _, d in modes)
    s = _scaling(Lmid, dmax + 1)
    g0 = _gain_estimate(Lmid)

    def dim(d: int) -> int:
        return nt + ny * (d + 1)

    Tinv = {d: np.diag(1.0 / s[: dim(d)]) for d in {m[1] for m in modes}}

    def Sc(d: int) -> np.ndarray:
        return np.diag(np.concatenate([s[: dim(d)], [1.0]]))

    P = {m: cp.Variable((dim(m[1]), dim(m[1])), symmetric=True) for m in modes}
    g2 = (gamma / g0) ** 2
    tm = cp.Variable()
    cons = [P[m] >> tm * np.eye(dim(m[1])) for m in modes]
    cons += [P[m] << PMAX * np.eye(dim(m[1])) for m in modes]
    lams: list[tuple[Any, float]] = []
    Ss: list[tuple[Any, Any, np.ndarray] | None] = []
    for p in polys:
        tr = p.tr
        na = dim(tr.a[1])
        nin = na + 1
        Sa = Sc(tr.a[1])
        Fs = [Tinv[tr.b[1]] @ F @ Sa for F in p.F]
        Zs = [Z @ Sa / g0 for Z in p.Z]
        E = np.zeros((na, nin))
        E[:, :na] = np.eye(na)
        W = np.zeros((nin, nin))
        W[na, na] = 1.0
        lam = None
        if p.q is not None:
            qs = [Sa.T @ q @ Sa for q in p.q]
            qn = max(np.abs(qs[0] + glo * qs[1] + glo**2 * qs[2]).max(), 1e-300)
            lam = cp.Variable(nonneg=True)
            lams.append((lam, qn))

        qsn = [q / qn for q in qs] if lam is not None else None
        M = partial(_expr, Fs, Zs, P[tr.a], P[tr.b], E, W, g2, lam, qsn)
        if p.convex:
            cons += [M(glo) << -tm * np.eye(nin), M(ghi) << -tm * np.eye(nin)]
            Ss.append(None)
        else:
            M0, Mp, Mm = M(0.0), M(1.0), M(-1.0)
            M1, M2 = (Mp - Mm) / 2, (Mp + Mm) / 2 - M0
            S = cp.Variable((nin, nin), symmetric=True)
            U = cp.Variable((nin, nin))
            G = U - U.T  # skew: with it the S-procedure is lossless for one parameter
            Ss.append((S, G, Sa))
            X = cp.bmat([[M0 - glo * ghi * S, M1 / 2 + (glo + ghi) / 2 * S + G],
                         [M1 / 2 + (glo + ghi) / 2 * S - G, M2 - S]])  # fmt: skip
            cons += [S >> 0, (X + X.T) / 2 << -tm * np.eye(2 * nin)]
    prob = cp.Problem(cp.Maximize(tm), cons)

    def out(**kw: Any) -> IntervalCert:
        base: dict[str, Any] = dict(
            certified=False, scope="not certified", gamma=None, eps=eps, dt=dt,
            rho_bounds=sch.rho_bounds, g_range=(glo, ghi), g_rho=sch.g_range()[2:], max_eig=None,
            min_P=None, dense_rho=0, dense_worst=None, dense_worst_rho=None,
            modes=len(modes), transitions=len(trans), lifted=sum(x is not None for x in Ss),
            status="", time_s=time.perf_counter() - t0,
        )  # fmt: skip
        base.update(kw)
        return IntervalCert(**base)

    try:
        with warnings.catch_warnings():  # "inaccurate": the numpy re-check decides, not the status
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver="CLARABEL", verbose=verbose)
    except cp.error.SolverError as e:  # pragma: no cover - reported
        return out(status=f"solver error: {e}")
    st = str(prob.status)
    if st not in ("optimal", "optimal_inaccurate") or any(P[m].value is None for m in modes):
        return out(status=st)
    st += f", margin {float(tm.value):.3g} (scaled)"
    # --- back to SI and re-check with numpy
    Pv = {m: g0**2 * (Tinv[m[1]].T @ np.asarray(P[m].value) @ Tinv[m[1]]) for m in modes}
    lv = [g0**2 * float(max(x.value, 0.0)) / qn for x, qn in lams]
    gam = float(gamma)
    worst = _proof_worst(polys, Ss, Pv, lv, gam, glo, ghi, g0)
    minp = min(rel_min_eig(Pv[m]) for m in modes)
    ok = worst < 0 and minp > 0
    dworst, dr = -math.inf, None
    if ok and len(rho_dense) > 0:
        dworst, dr = _dense_worst(ctrl, plant, rho_dense, N, dm, dM, eps, dt, Pv, lv, gam, modes)
        ok = dworst < 0
    scope = f"gain piece [{glo:.4f}, {ghi:.4f}]" if ok else "not certified"
    return out(
        certified=ok, scope=scope, gamma=gam if ok else None, max_eig=worst, min_P=minp,
        dense_rho=len(rho_dense) if worst < 0 else 0, dense_worst=None if dr is None else dworst,
        dense_worst_rho=dr, status=st, P=Pv, lam=lv,
        message="" if ok else ("proof LMIs fail the re-check" if worst >= 0 or minp <= 0
                               else f"dense re-check fails at rho {dr:.4g}"),
    )  # fmt: skip


__all__ = ["IntervalCert", "Schedule", "certify_interval", "schedule", "step_loop_g"]


def _proof_worst(polys, Ss, Pv, lv, gam, glo, ghi, g0) -> float:  # fmt: skip
    """The proof LMIs of every transition re-checked in SI with numpy: the worst relative
    max eigenvalue over the gain piece [glo, ghi] (< 0: the proof holds)."""
    worst = -math.inf
    it = iter(lv)
    for p, Sx in zip(polys, Ss, strict=True):
        lam_v = next(it) if p.q is not None else 0.0
        if Sx is None:
            ends = [_lmi_si(p, Pv, lam_v, gam, g) for g in (glo, ghi)]
            # M(g) = (1-s) M(glo) + s M(ghi) - s (1-s) (ghi-glo)^2 M2: convexity needs M2 >= 0
            # (true in exact arithmetic); a rounding defect of M2 is charged to the bound
            Mm, d = _lmi_si(p, Pv, lam_v, gam, -1.0)
            M0, _ = _lmi_si(p, Pv, lam_v, gam, 0.0)
            Mp, _ = _lmi_si(p, Pv, lam_v, gam, 1.0)
            defect = max(0.0, rel_max_eig(-((Mp + Mm) / 2 - M0), d))
            worst = max(worst, max(rel_max_eig(M, dd) for M, dd in ends)
                        + 0.25 * (ghi - glo) ** 2 * defect)  # fmt: skip
        else:
            S, G, Sa = Sx
            Sinv = np.linalg.inv(Sa)
            S_si = g0**2 * (Sinv.T @ np.asarray(S.value) @ Sinv)
            w, V = np.linalg.eigh((S_si + S_si.T) / 2)
            S_si = (V * np.maximum(w, 0.0)) @ V.T  # S >= 0 exactly (re-checked as it is)
            G_si = g0**2 * (Sinv.T @ np.asarray(G.value) @ Sinv)
            X, d = _lifted_si(p, Pv, lam_v, gam, S_si, (G_si - G_si.T) / 2, glo, ghi)
            worst = max(worst, rel_max_eig(X, d))
    return worst


def _dense_worst(ctrl, plant, rho_dense, N, dm, dM, eps, dt, Pv, lv, gam, modes):  # fmt: skip
    """The storage function re-checked on the simulator's step at every rho of rho_dense:
    (worst relative max eigenvalue, its rho)."""
    dworst, dr = -math.inf, None
    Oms = np.asarray(ctrl.trigger.Omega, float)
    Oms = Oms / np.trace(Oms)
    for r in rho_dense:
        trs = transitions(step_loop(ctrl, plant, float(r), dt), N, dm, dM, eps, Oms)
        w_ = recheck(trs, Pv, lv, gam, modes)[0]
        if w_ > dworst:
            dworst, dr = w_, float(r)
    return dworst, dr
