"""Certification of a retarded DOFC for the sampled, event-triggered, delayed loop.

Closed loop (paper eq. 15, as built by ``design.closed_loop.closed_loop``), theta = [x; xt]:

    dtheta/dt = A0 theta + A1 theta(t - eta) + A2 e + A3 w,   z = Cz theta,
    y(t - eta) = Xi theta(t - eta),     tau_m <= eta(t) <= eta_M = h + tau_M,
    trigger (16):  e' Omega e <= eps^2 (e + Xi theta(t-eta))' Omega (e + Xi theta(t-eta)).

``certify(ctrl)`` proves  ||z||_2 <= gamma ||w||_2  (w = road rate dzr/dt in m/s,
z = [zs'' (m/s^2), zs - zu (m)], gamma in (m/s^2|m)/(m/s)) for every delay
pattern eta(t) in [tau_m, eta_M] (no bound on deta/dt), every trigger error
allowed by (16) and every *constant* rho in the scope reported:

* method "wirtinger": augmented Lyapunov-Krasovskii functional
  V1 = eta_a' P eta_a, eta_a = [theta; int_{t-tau_m}^t theta; int_{t-eta_M}^{t-tau_m} theta],
  the Wirtinger-based integral inequality (Seuret & Gouaisbaut 2013) on both
  integral terms and the reciprocally convex combination (Park, Ko & Jeong
  2011) on the interval delay.  The LMI is affine in eta(t): it is imposed at
  eta = tau_m and eta = eta_M.  Derivation block by block: docs/comfort.md.
* method "jensen": exactly Theorem 1 of the paper as in ``design.theorem1``
  (``theorem1_matrix``; tested to agree entry by entry).

One common set of LK matrices over a grid of rho values (both vertices
included), then a dense a-posteriori re-check at >= 200 rho values with the
decision variables fixed.  If the closed-loop matrices are affine in rho
(e.g. Df and Cf shared by the vertices, or a rho-independent controller), the vertex
LMIs with common variables are an exact proof for the whole interval.

Units: SI in the API (s, m, N).  Internally time, state, disturbance and
output coordinates are rescaled from the data (see ``_Precond``), so the
result does not depend on the units the model is written in (``perf``
weights let a model in other units report gamma in SI).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from can_hil.control.controller import Controller, check_network
from can_hil.design.certify.certproblem import _Problem
from can_hil.design.certify.wirtinger import (
    NY,
    Loop,
    _balancing,
    _Precond,
    is_affine_in_rho,
    loop_at,
    scheduled_extremes,
    theta_lmi,
)
from can_hil.design.closed_loop import ClosedLoop
from can_hil.design.pade import delayed_max_real
from can_hil.design.solver.lmiform import _Solve
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar

SCOPE_AFFINE = "interval (affine, exact)"
SCOPE_SCHEDULED = "interval (affine in the scheduled gain, exact)"
SCOPE_VERTICES = "vertices only"
SCOPE_NONE = "none"


# The fields of a finished (re-checked) certificate that every result carries.
_FINISH_KEYS = (
    "gamma",
    "lmi_max_eig",
    "dense_worst_rho",
    "lmi_max_eig_grid",
    "pos_min_eig",
    "worst_margin",
    "Omega",
    "rho_checked",
    "rho_dense",
    "values",
)


def scope_grid(n: int, m: int) -> str:
    return f"interval (common certificate, grid {n} + dense recheck {m})"


# =========================================================================== result


@dataclass
class CertResult:
    controller: str
    certified: bool
    gamma: float | None  # (m/s^2|m)/(m/s) (or the reporting units of perf)
    scope: str
    interval_certified: bool
    method: str
    rho_checked: list[float]  # rho values of the LMIs solved jointly
    rho_dense: int  # number of rho values of the a-posteriori re-check
    lmi_max_eig: float | None  # worst max eigenvalue over the dense re-check (internal units)
    lmi_max_eig_grid: float | None  # worst over the solved LMIs (numpy, at the returned values)
    pos_min_eig: dict[str, float] | None
    worst_margin: float | None
    lower_bounds: dict[str, Any]
    eps: float
    Omega: np.ndarray | None
    affine: bool
    affine_deviation: float
    timing: dict[str, float]
    message: str = ""
    gamma_vertices: float | None = None
    dense_worst_rho: float | None = None
    n_solves: int = 0
    solver_iterations: int = 0
    stable: bool = True  # False: refused, unstable with an admissible constant delay
    rho_range: tuple[float, float] | None = None  # the controller's [rho_min, rho_max]
    values: dict[str, np.ndarray] | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in self.__dict__.items() if k != "values"}
        d["Omega"] = None if self.Omega is None else self.Omega.tolist()
        return d


# =========================================================================== main entry


def _stability_check(
    ctrl: Controller, plant: QuarterCar, rhos: Sequence[float], taus: Sequence[float], Wz, ww
) -> tuple[bool, str]:
    for r in rhos:
        L = loop_at(ctrl, plant, r, Wz, ww)
        cl = ClosedLoop(r, L.A0, L.A1, L.A2, L.A3, L.Cz, L.Xi)
        for tau in taus:
            mr = (
                delayed_max_real(cl, tau)
                if tau > 0
                else float(np.linalg.eigvals(cl.delay_free).real.max())
            )
            if not mr < 0:
                return False, (
                    f"closed loop unstable at rho = {r:.6g} with the admissible constant delay "
                    f"{tau:g} s (max Re {mr:.4g} 1/s): no certificate can exist"
                )
    return True, ""


def hinf_norm(L: Loop, tau: float | None, w_lo: float = 1e-2, w_hi: float = 1e4) -> float:
    """sup_w sigma_max(G(jw)) of w -> z with a constant delay tau on theta(t - eta) (None:
    delay-free), vectorized frequency sweep (rad per model time unit) + local refinement.
    Same definition as design.hinf.closed_loop_hinf (cross-checked in the tests); stability is
    checked separately."""
    n = L.A0.shape[0]
    I = np.eye(n)

    def gains(ws: np.ndarray) -> np.ndarray:
        jw = 1j * ws[:, None, None]
        if tau is None:
            M = jw * I - (L.A0 + L.A1)
        else:
            M = jw * I - L.A0 - L.A1 * np.exp(-1j * ws * tau)[:, None, None]
        G = L.Cz @ np.linalg.solve(M, np.broadcast_to(L.A3, (len(ws),) + L.A3.shape))
        return np.linalg.svd(G, compute_uv=False)[:, 0]

    ws = np.logspace(math.log10(w_lo), math.log10(w_hi), 3000)
    g = gains(ws)
    k = int(np.argmax(g))
    best = float(g[k])
    lo, hi = ws[max(k - 1, 0)], ws[min(k + 1, len(ws) - 1)]
    for _ in range(3):
        loc = np.linspace(lo, hi, 200)
        lv = gains(loc)
        j = int(np.argmax(lv))
        best = max(best, float(lv[j]))
        lo, hi = loc[max(j - 1, 0)], loc[min(j + 1, len(loc) - 1)]
    return best


def _hinf_bounds(
    ctrl: Controller, plant: QuarterCar, rhos: Sequence[float], tau_m: float, eta_M: float, Wz, ww
) -> dict[str, Any]:
    """H-infinity norms w -> z (design.hinf.closed_loop_hinf): delay-free (reference only when
    tau_m > 0) and with the admissible constant delays tau_m and eta_M (rigorous
    lower bounds of any Theorem-1 gamma)."""
    out: dict[str, Any] = {"delay_free": 0.0, "const_delay": 0.0, "per_rho": {}}
    for r in rhos:
        L = loop_at(ctrl, plant, r, Wz, ww)  # stability was checked before (Pade, 41 rho)
        h0 = hinf_norm(L, None)
        hd = [hinf_norm(L, t) for t in sorted({tau_m, eta_M * (1 - 1e-9)}) if t > 0]
        out["per_rho"][f"{r:.6g}"] = [h0] + hd
        out["delay_free"] = max(out["delay_free"], h0)
        out["const_delay"] = max([out["const_delay"]] + hd)
    return out


def _grid(rho_grid: int | Sequence[float], lo: float, hi: float) -> list[float]:
    if isinstance(rho_grid, int | np.integer):
        if rho_grid < 2:
            raise ValueError("rho_grid must have at least the two vertices")
        return [float(r) for r in np.linspace(lo, hi, int(rho_grid))]
    g = sorted({float(r) for r in rho_grid} | {lo, hi})
    if g[0] < lo - 1e-12 or g[-1] > hi + 1e-12:
        raise ValueError(f"rho grid must lie in the bounds [{lo}, {hi}]")
    return g


class _Certifier:
    def __init__(self, ctrl, plant, h, tau_m, tau_M, eps, Omega, method, Wz, ww) -> None:
        self.ctrl, self.plant = ctrl, plant
        self.tau_m, self.eta_M = tau_m, h + tau_M
        self.eps = eps
        self.triggered = eps > 0
        self.method = method
        self.Wz, self.ww = Wz, ww
        self.omega_free = isinstance(Omega, str) and Omega == "free"
        Om0 = ctrl.trigger.Omega if (Omega is None or self.omega_free) else np.asarray(Omega, float)
        self.Om0 = Om0
        self.n_solves = 0
        self.iters = 0
        self.solver = "IPM"
        self.solve_time = 0.0

    def precond(self, g_lo: float) -> None:
        lo, hi = self.ctrl.rho_bounds
        loops = [
            loop_at(self.ctrl, self.plant, r, self.Wz, self.ww) for r in (lo, (lo + hi) / 2, hi)
        ]
        T = _balancing(loops)
        Lc = np.linalg.cholesky(self.Om0)
        Ly = np.linalg.inv(Lc).T  # Ly' Om0 Ly = I
        pc = _Precond(T, self.eta_M, 1.0 / max(g_lo, 1e-12), Ly)
        # two scalar balances (data-driven): |A3| ~ |Cz| for the state, |A2| ~ |Xi| for y
        Lb = pc.loop(loops[-1])
        sx = math.sqrt(
            float(np.linalg.norm(Lb.A3, 2)) / max(float(np.linalg.norm(Lb.Cz, 2)), 1e-300)
        )
        pc = replace(pc, T=T * sx)
        Lb = pc.loop(loops[-1])
        if self.triggered:
            se = math.sqrt(
                float(np.linalg.norm(Lb.Xi, 2)) / max(float(np.linalg.norm(Lb.A2, 2)), 1e-300)
            )
            pc = replace(pc, Ly=Ly * se)
        self.pc = pc

    def problem(self, rhos: Sequence[float]) -> _Problem:
        pc = self.pc
        loops = [pc.loop(loop_at(self.ctrl, self.plant, r, self.Wz, self.ww)) for r in rhos]
        pr = _Problem(
            loops,
            self.tau_m / pc.tc,
            self.eta_M / pc.tc,
            self.eps**2,
            self.triggered,
            self.method,
            self.omega_free,
        )
        pr.solver = getattr(self, "solver", "IPM")
        return pr

    def _count(self, s: _Solve) -> None:
        self.n_solves += 1
        self.iters += s.iterations
        self.solve_time += s.time_s

    def solve(
        self, rhos: Sequence[float], g_lo_bar: float, rtol: float = 1e-3
    ) -> dict[str, Any] | None:
        """Smallest certified gammabar^2 on these rho (common variables), or None."""
        pr = self.problem(rhos)
        g_min, s, chk = pr.minimize()
        self._count(s)
        best = None
        if g_min is not None and chk is not None and chk["ok"]:
            # the interior-point iterate is strictly feasible: certified at gamma_min itself
            best = {**chk, "g": g_min, "g_min": g_min, "solve": s, "t": None}
        if best is None and g_min is not None:
            for bo in (rtol / 10, rtol, 3 * rtol, 10 * rtol, 30 * rtol):
                g = g_min * (1 + bo) ** 2
                out = pr.margin(g)
                self._count(out["solve"])
                if out["ok"]:
                    best = {**out, "g": g, "g_min": g_min}
                    break
        if best is None:
            # bisection on the margin problem from a feasible upper end (gamma^2 values);
            # internal gamma ~ gamma / gamma_lo, so gammabar^2 = 1e4 is gamma = 100 gamma_lo
            lo = g_lo_bar**2
            tries = [max(g_min or 0.0, lo, 1.0) * 1.1, 1e4] if g_min is not None else [1e4]
            for hi in tries:
                out = pr.margin(hi)
                self._count(out["solve"])
                if out["ok"]:
                    best = {**out, "g": hi, "g_min": g_min}
                    break
                if out.get("t") is not None and out["t"] < 0 and hi >= 1e4:
                    break  # infeasible with a negative margin even at gamma = 100 gamma_lo
                lo = hi
            if best is not None:
                while math.sqrt(best["g"]) - math.sqrt(lo) > rtol * math.sqrt(best["g"]):
                    mid = math.sqrt(lo * best["g"])
                    out = pr.margin(mid)
                    self._count(out["solve"])
                    if out["ok"]:
                        best = {**out, "g": mid, "g_min": g_min}
                    else:
                        lo = mid
        if best is not None:
            best["problem"] = pr
        return best

    def dense(
        self, vals: dict[str, np.ndarray], g: float, rhos: Sequence[float]
    ) -> tuple[float, float | None]:
        """max eigenvalue of every Theta(rho, eta) with the variables fixed (direct evaluation)."""
        pr = self.problem(rhos)
        worst, wrho = -np.inf, None
        for L in pr.loops:
            for eta in pr.etas:
                M = theta_lmi(L, eta, pr.tau_m, pr.eta_M, pr.eps2, pr.triggered, pr.method, g)
                vv = dict(vals)
                e = float(np.linalg.eigvalsh(M.evaluate(vv)).max())
                if e > worst:
                    worst, wrho = e, L.rho
        return worst, wrho


@dataclass
class _Run:
    """One certify() call: its settings, its certifier and what the stages found, so each
    stage reads them by name (`certify` calls the stages in order)."""

    ctrl: Controller
    method: str
    eps: float
    lo: float
    hi: float
    grid: list[float]
    dense_rhos: list[float]
    c: _Certifier
    affine: bool
    dev: float
    rtol: float
    t_all: float
    timing: dict[str, float] = field(default_factory=dict)
    lb: dict[str, Any] = field(default_factory=dict)  # the H-inf lower bounds
    sw: float = 1.0  # gamma scale of the preconditioned problem
    g_lo_bar: float = 0.0  # the lower bound, preconditioned

    def result(self, **kw: Any) -> CertResult:
        """The CertResult: "not certified" defaults, overridden by kw."""
        c, timing = self.c, self.timing
        timing["total_s"] = time.perf_counter() - self.t_all
        timing["solver_s"] = c.solve_time
        base: dict[str, Any] = dict(
            controller=self.ctrl.name,
            certified=False,
            gamma=None,
            scope=SCOPE_NONE,
            interval_certified=False,
            method=self.method,
            rho_checked=[],
            rho_dense=0,
            lmi_max_eig=None,
            lmi_max_eig_grid=None,
            pos_min_eig=None,
            worst_margin=None,
            lower_bounds={},
            eps=self.eps,
            Omega=None,
            affine=self.affine,
            affine_deviation=self.dev,
            timing=timing,
            n_solves=c.n_solves,
            solver_iterations=c.iters,
            rho_range=(self.lo, self.hi),
        )
        base.update(kw)
        return CertResult(**base)

    def finish(self, best: dict[str, Any], rhos: Sequence[float], msg: str = "") -> dict[str, Any]:
        """A solved certificate re-checked: gamma in SI, the dense re-check over rho, the
        trigger's Omega back in SI and the cross-check against the lower bound."""
        c, lb = self.c, self.lb
        vals = best["vals"]
        gam = math.sqrt(best["g"]) / self.sw
        t0 = time.perf_counter()
        worst, wrho = c.dense(vals, best["g"], self.dense_rhos)
        self.timing["dense_s"] = time.perf_counter() - t0
        Om = None
        if c.triggered:
            Omb = vals["Om"] * np.eye(NY) if np.ndim(vals["Om"]) == 0 else vals["Om"]
            Om = np.linalg.inv(c.pc.Ly).T @ Omb @ np.linalg.inv(c.pc.Ly)
        cross = gam >= lb["const_delay"] * (1 - 1e-6)
        notes = []
        if not cross:
            notes.append(
                f"CROSS-CHECK FAILED: gamma {gam:.6g} below the constant-delay H-inf norm "
                f"{lb['const_delay']:.6g}"
            )
        if lb["delay_free"] > gam:
            notes.append(f"note: delay-free norm {lb['delay_free']:.6g} exceeds gamma")
        return dict(
            gamma=gam,
            lmi_max_eig=worst,
            dense_worst_rho=wrho,
            lmi_max_eig_grid=max(best["maxeig"]),
            pos_min_eig=best["mineig"],
            worst_margin=best["worst"],
            Omega=Om,
            rho_checked=list(rhos),
            rho_dense=len(self.dense_rhos),
            values=vals,
            cross_ok=cross,
            msg=" ; ".join(notes + [msg]),
        )


def certify(
    ctrl: Controller,
    plant: QuarterCar | None = None,
    h: float | None = None,
    tau_m: float | None = None,
    tau_M: float | None = None,
    eps: float | None = None,
    Omega: np.ndarray | str | None = None,
    rho_grid: int | Sequence[float] = 9,
    method: str = "wirtinger",
    solver: str = "IPM",
    n_dense: int = 201,
    perf: tuple[np.ndarray, float] | None = None,
    refine: int = 2,
    rtol: float = 1e-3,
) -> CertResult:
    """Certify the H-infinity level gamma of ``ctrl`` on the sampled, event-triggered loop.

    ctrl: ``can_hil.control.controller.Controller`` (1 or 2 vertices; interpolated as the
        ECU does, uf = rho u).
    plant: QuarterCar (default: the controller file's plant, else Table 1).
    h, tau_m, tau_M: sampling period and delay bounds (s), default the controller's
        network; eta in [tau_m, h + tau_M].
    eps, Omega: trigger (default: the controller's eps; Omega = the controller's
        Omega up to a free positive scale, which is the trigger that runs;
        "free" = any Omega > 0; or a 2x2 array).  eps = 0: time-triggered.
    rho_grid: number of equally spaced rho in [rho_min, rho_max] (vertices
        included) or an explicit list; the LMIs at all of them share one set
        of LK matrices.
    method: "wirtinger" (default) or "jensen" (= the paper's Theorem 1).
    solver: "IPM" (default: lmisolve.py, structured interior point, ~10x faster
        than Clarabel on the 59 x 59 Wirtinger LMIs) or "CLARABEL" (same SDP).
    n_dense: rho values of the a-posteriori re-check (variables fixed).
    perf: (Wz, ww) when the model is not in SI: performance output Wz z and
        w_model = ww * w_reported.  gamma is then in the reported units.
    refine: how many times the grid is refined with the worst dense points
        when the re-check fails.

    Returns a CertResult; never raises for "not certified".

    Stages: the settings checked (`_settings`); 1. stability with constant delays and
    2. the H-inf lower bounds (`_necessary`); then the exact LMIs when the loop is affine
    in rho or in one scheduled gain (`_exact`), else the grid with refinement
    (`_on_grid`) and 3. the vertices only when the grid fails (`_at_vertices`).
    """
    t_all = time.perf_counter()
    run, plant, tau_m, eta_M, Wz, ww = _settings(
        ctrl, plant, h, tau_m, tau_M, eps, Omega, rho_grid, method, solver, n_dense, perf
    )
    run.rtol, run.t_all = rtol, t_all
    # else affine in one scheduled gain g(rho)?  Then the two rho where g is extreme suffice
    lo, hi = run.lo, run.hi
    sched, _, sched_rhos = (False, 0.0, (lo, hi)) if run.affine else scheduled_extremes(ctrl, plant)
    refused = _necessary(run, plant, tau_m, eta_M, Wz, ww)
    if refused is not None:
        return refused
    t0 = time.perf_counter()
    if run.affine or sched:
        return _exact(run, [lo, hi] if run.affine else sorted(sched_rhos), t0)
    done, best, rhos, msgs = _on_grid(run, refine, t0)
    if done is not None:
        return done
    return _at_vertices(run, best, rhos, msgs, t0)


def _settings(
    ctrl: Controller,
    plant: QuarterCar | None,
    h: float | None,
    tau_m: float | None,
    tau_M: float | None,
    eps: float | None,
    Omega: np.ndarray | str | None,
    rho_grid: int | Sequence[float],
    method: str,
    solver: str,
    n_dense: int,
    perf: tuple[np.ndarray, float] | None,
) -> tuple[_Run, QuarterCar, float, float, np.ndarray | None, float]:
    """certify()'s arguments checked (InputError naming the bad one) and defaulted from the
    controller: (run, plant, tau_m (s), eta_M = h + tau_M (s), Wz, ww)."""
    solver = solver.upper()
    if solver not in ("CLARABEL", "IPM"):
        raise InputError("solver must be 'IPM' (structured, lmisolve.py) or 'CLARABEL'")
    method = method.lower()
    if method not in ("wirtinger", "jensen"):
        raise InputError(f"method must be 'wirtinger' or 'jensen', got {method!r}")
    if plant is None:
        plant = QuarterCar(**ctrl.plant) if ctrl.plant else QuarterCar()
    h = ctrl.network.h if h is None else h
    tau_m = ctrl.network.tau_m if tau_m is None else tau_m
    tau_M = ctrl.network.tau_M if tau_M is None else tau_M
    check_network(h, tau_m, tau_M)
    eps = float(ctrl.trigger.eps if eps is None else eps)
    if not (0 <= eps < 1):
        raise InputError(f"eps must lie in [0, 1) (the e row needs eps < 1), got {eps}")
    Wz, ww = (None, 1.0) if perf is None else (np.asarray(perf[0], float), float(perf[1]))
    lo, hi = ctrl.rho_bounds
    grid = [round(r, 12) for r in _grid(rho_grid, lo, hi)]
    dense_rhos = sorted({round(float(r), 12) for r in np.linspace(lo, hi, n_dense)} | set(grid))
    c = _Certifier(ctrl, plant, h, tau_m, tau_M, eps, Omega, method, Wz, ww)
    c.solver = solver
    affine, dev = is_affine_in_rho(ctrl, plant)
    run = _Run(ctrl, method, eps, lo, hi, grid, dense_rhos, c, affine, dev, 0.0, 0.0)
    return run, plant, tau_m, h + tau_M, Wz, ww


def _necessary(
    run: _Run,
    plant: QuarterCar,
    tau_m: float,
    eta_M: float,
    Wz: np.ndarray | None,
    ww: float,
) -> CertResult | None:
    """1. The necessary condition: stable with the admissible constant delays at every rho
    (else the refusal).  2. The independent H-inf lower bounds, which also precondition
    the certifier.  None: go on."""
    ctrl, lo, hi, timing = run.ctrl, run.lo, run.hi, run.timing
    t0 = time.perf_counter()
    stab_rhos = np.linspace(lo, hi, 41).tolist()
    ok, why = _stability_check(ctrl, plant, stab_rhos, [tau_m, eta_M * (1 - 1e-9)], Wz, ww)
    timing["stability_s"] = time.perf_counter() - t0
    if not ok:
        return run.result(message="not certified: " + why, stable=False)
    t0 = time.perf_counter()
    lb = _hinf_bounds(ctrl, plant, [lo, (lo + hi) / 2, hi], tau_m, eta_M, Wz, ww)
    timing["hinf_s"] = time.perf_counter() - t0
    g_lo = lb["const_delay"] or lb["delay_free"]
    run.c.precond(g_lo)
    run.lb, run.sw = lb, run.c.pc.sw
    run.g_lo_bar = g_lo * run.sw
    return None


def _exact(run: _Run, rhos: list[float], t0: float) -> CertResult:
    """The loop affine in rho (or in one scheduled gain): the LMIs at the two ends (or at
    the two rho where the gain is extreme) are a proof for the whole interval."""
    c, affine = run.c, run.affine
    scope = SCOPE_AFFINE if affine else SCOPE_SCHEDULED
    what = "vertex" if affine else "extreme-gain"
    best = c.solve(rhos, run.g_lo_bar, run.rtol)
    run.timing["sdp_s"] = time.perf_counter() - t0
    if best is None:
        return run.result(
            message=f"not certified: the {what} LMIs (loop affine in "
            + ("rho" if affine else "the scheduled gain")
            + ") are infeasible"
        )
    f = run.finish(best, rhos)
    ok = f["cross_ok"] and f["lmi_max_eig"] < 0
    return run.result(
        certified=ok,
        interval_certified=ok,
        scope=scope if ok else SCOPE_NONE,
        lower_bounds=run.lb,
        n_solves=c.n_solves,
        solver_iterations=c.iters,
        gamma_vertices=f["gamma"],
        message=f["msg"]
        or (
            "closed loop affine in rho: vertex LMIs are exact"
            if affine
            else "closed loop affine in the scheduled gain g = rho s(rho): the LMIs at "
            f"rho = {rhos[0]:.6g} and {rhos[1]:.6g} (g smallest and largest) are exact"
        ),
        **{k: f[k] for k in _FINISH_KEYS},
    )


def _on_grid(
    run: _Run, refine: int, t0: float
) -> tuple[CertResult | None, dict[str, Any] | None, list[float], list[str]]:
    """One certificate on the rho grid, re-checked densely; the grid refined with the worst
    dense rho up to `refine` times.  (result, _, _, _) when certified, else (None, the last
    solution or None, the last grid, what failed)."""
    c = run.c
    rhos = list(run.grid)
    msgs: list[str] = []
    best = None
    for _ in range(refine + 1):
        best = c.solve(rhos, run.g_lo_bar, run.rtol)
        if best is None:
            msgs.append(f"no common certificate on the grid of {len(rhos)} rho values")
            break
        f = run.finish(best, rhos)
        if f["lmi_max_eig"] < 0 and f["cross_ok"]:
            run.timing["sdp_s"] = time.perf_counter() - t0
            done = run.result(
                certified=True,
                interval_certified=True,
                scope=scope_grid(len(rhos), len(run.dense_rhos)),
                lower_bounds=run.lb,
                n_solves=c.n_solves,
                solver_iterations=c.iters,
                message=f["msg"],
                **{kk: f[kk] for kk in _FINISH_KEYS},
            )
            return done, best, rhos, msgs
        msgs.append(
            f"grid {len(rhos)}: dense re-check fails (max eig {f['lmi_max_eig']:.3g} at rho = "
            f"{f['dense_worst_rho']:.6g})"
        )
        rhos = sorted(set(rhos) | {float(f["dense_worst_rho"])})
    return None, best, rhos, msgs


def _at_vertices(
    run: _Run, best: dict[str, Any] | None, rhos: list[float], msgs: list[str], t0: float
) -> CertResult:
    """3. The grid failed: certify at the vertices only (no guarantee between them)."""
    c = run.c
    rv = [run.lo, run.hi]
    if len(rhos) == 2 and best is None:  # the grid WAS the vertices
        best = None
    elif len(run.grid) == 2 and best is not None:
        pass  # the vertex solution is at hand (its dense re-check failed)
    else:
        best = c.solve(rv, run.g_lo_bar, run.rtol)
    run.timing["sdp_s"] = time.perf_counter() - t0
    if best is None:
        return run.result(
            lower_bounds=run.lb,
            message="not certified: " + "; ".join(msgs + ["vertex LMIs infeasible"]),
        )
    f = run.finish(best, rv)
    ok = f["cross_ok"]
    return run.result(
        certified=ok,
        interval_certified=False,
        scope=SCOPE_VERTICES if ok else SCOPE_NONE,
        lower_bounds=run.lb,
        n_solves=c.n_solves,
        solver_iterations=c.iters,
        gamma_vertices=f["gamma"],
        message="; ".join(
            msgs
            + [
                "certified at the vertices only: NO guarantee between them"
                + (
                    f" (dense re-check max eig {f['lmi_max_eig']:.3g} at rho = "
                    f"{f['dense_worst_rho']:.6g})"
                    if f["lmi_max_eig"] >= 0
                    else ""
                )
            ]
        ),
        **{kk: f[kk] for kk in _FINISH_KEYS},
    )
