"""Theorem 1 (eqs. 21-22): certify a GIVEN controller.

An LMI in P, Q1, Q2, R1, R2, S, Omega (eps fixed), minimizing gamma^2, with
the event-trigger constraint (16) e' Omega e <= eps^2 (e + Xi theta_eta)'
Omega (...).  The inverses -R_i^{-1}, -(eps^2 Omega)^{-1} of Phi22 are
removed *exactly* by a congruence with diag(I, eps^2 Omega, R1, R2) on the
last columns.  The derivation of every block is in docs/lmi.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
from scipy import linalg as sla

from can_hil.control.controller import (
    Controller,
    Network,
    check_network,
    check_trigger,
)
from can_hil.design import settings
from can_hil.design.closed_loop import ClosedLoop, closed_loop, delay_free_eigs
from can_hil.design.hinf import closed_loop_hinf
from can_hil.design.solver.sdp import (
    ANALYSIS_REG,
    CHECK_TOL,
    GAMMA_UNIT_TXT,
    LMI_MARGIN,
    NW,
    NX,
    NY,
    POS_MARGIN_FRACTION,
    Progress,
    Scaling,
    SolveInfo,
    check_solver,
    delay_blocks,
    max_eig,
    plant_scaling,
    solve_sdp,
    status_word,
    sym,
    sym2,
)
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar

# --------------------------------------------------------------------------- Theorem 1


def theorem1_matrix(
    cl: ClosedLoop, v: dict[str, Any], tau_m: float, eta_M: float, triggered: bool, numeric: bool
) -> Any:
    """Theta_j = Phi11_j - Phi12_j Phi22_j^{-1} Phi12_j' of eqs. 21/34, for a GIVEN controller.

    Row blocks of xi (eq. 32): theta, theta(t-eta(t)), theta(t-tau_m),
    theta(t-eta_M), e (only if triggered), w.  With the controller fixed the
    four Schur columns of Phi12 are data times variables, so their Schur
    complements are linear and are added directly (exactly equivalent to
    eq. 21, and smaller):
        z'z             -> E0' Cz' Cz E0
        eps^2 y~' Om y~ -> eps^2 Et' Om Et,     Et = [0 Xi 0 0 I 0]
        thetadot' (tau_m^2 R1 + (eta_M - tau_m)^2 R2) thetadot -> Ad' (...) Ad
    v holds P, Q1, Q2, R1, R2, S, Om (= Omega), eps2 (= eps^2), g (= gamma^2).
    """
    n = cl.A0.shape[0]
    P, Q1, Q2, R1, R2, S = (v[k] for k in ("P", "Q1", "Q2", "R1", "R2", "S"))
    d = eta_M - tau_m
    Z = np.zeros
    iw = 5 if triggered else 4
    sizes = [n, n, n, n] + ([NY] if triggered else []) + [NW]
    # dtheta/dt = Ad xi
    Ad = np.hstack([cl.A0, cl.A1, Z((n, n)), Z((n, n))] + ([cl.A2] if triggered else []) + [cl.A3])
    b: dict[tuple[int, int], Any] = {
        (0, 0): P @ cl.A0 + cl.A0.T @ P + Q1 - R1 + cl.Cz.T @ cl.Cz,
        (0, 1): P @ cl.A1,
        (0, iw): P @ cl.A3,
        **delay_blocks(Q1, Q2, R1, R2, S, v["g"], iw),
    }
    if triggered:
        b[(0, 4)] = P @ cl.A2
        b[(4, 4)] = -v["Om"]
    M = sym(sizes, b, numeric)
    Rt = tau_m**2 * R1 + d**2 * R2
    M = M + Ad.T @ Rt @ Ad
    if triggered:
        Et = np.hstack([Z((NY, n)), cl.Xi, Z((NY, n)), Z((NY, n)), np.eye(NY), Z((NY, NW))])
        M = M + Et.T @ (v["eps2"] * v["Om"]) @ Et
    return M


@dataclass
class AnalysisResult:
    """Theorem 1 for a given controller.

    gamma: smallest certified H-infinity level (None when the LMIs are
    infeasible); certified: the solve was accurate, the LMIs hold at the
    returned values (our own eigenvalue check) and, when a claim was given,
    gamma <= claim (1 + CHECK_TOL).
    """

    controller: str
    status: str  # optimal | inaccurate | infeasible | solver_error
    certified: bool
    gamma: float | None
    gamma_claim: float | None
    eps: float
    Omega: np.ndarray | None  # (2, 2) SI weight used by the certificate (None if time-triggered)
    omega_mode: str  # "given" (controller's Omega up to a scale) or "free"
    rho_points: list[float]  # rho at which the LMIs were imposed
    lmi_max_eig: dict[str, list[float]]  # LMI name -> per-point max eigenvalue ("< 0" LMIs)
    lmi_min_eig: dict[str, float]  # "> 0" constraints -> min eigenvalue
    worst_margin: float | None  # min over all constraints of distance to violation (scaled)
    eigs: dict[str, list[complex]]  # delay-free closed-loop eigenvalues (1/s) per rho
    stable: dict[str, bool]
    solve: SolveInfo | None  # totals over all solves; status/residuals of the deciding one
    message: str = ""
    n_solves: int = 0
    gamma_min: float | None = None  # the minimization's gamma, before certification

    @property
    def solve_time_s(self) -> float:
        return 0.0 if self.solve is None else self.solve.solve_time_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "status": self.status,
            "certified": self.certified,
            "gamma": self.gamma,
            "gamma_claim": self.gamma_claim,
            "eps": self.eps,
            "Omega": None if self.Omega is None else self.Omega.tolist(),
            "omega_mode": self.omega_mode,
            "rho_points": self.rho_points,
            "lmi_max_eig": self.lmi_max_eig,
            "lmi_min_eig": self.lmi_min_eig,
            "worst_margin": self.worst_margin,
            "closed_loop_eigs": {
                k: [[float(z.real), float(z.imag)] for z in v] for k, v in self.eigs.items()
            },
            "stable": self.stable,
            "solve_time_s": self.solve_time_s,
            "solve": None if self.solve is None else self.solve.to_dict(),
            "n_solves": self.n_solves,
            "gamma_min": self.gamma_min,
            "message": self.message,
        }


def _analysis_coordinates(
    ctrl: Controller, plant: QuarterCar, sc: Scaling, reg: float = 1e-6
) -> np.ndarray:
    """theta = Tf thetabar used inside the Theorem-1 SDP (the LMIs are invariant).

    LMI-designed controllers are badly conditioned (the eq. 51 Af has
    singular values 1.2e4 .. 6e-6 and its closed loop has modes that are
    nearly uncontrollable and unobservable, so the Lyapunov matrices span
    ~12 decades).  In SI or diagonally scaled coordinates CLARABEL fails on
    the plain bounded-real lemma of that loop; in balanced coordinates of the
    delay-free loop (w -> z, gramians regularized by reg * I so the
    transformation stays bounded) it solves it in ~10 iterations.  Falls
    back to the diagonal plant scaling when the delay-free loop at rho_max
    is unstable (no gramians), e.g. for a destabilizing controller.
    """
    cl = closed_loop(ctrl, plant, ctrl.rho_bounds[1])
    D = np.diag(np.concatenate([sc.tx, np.ones(ctrl.nc)]))
    A = np.linalg.solve(D, cl.delay_free @ D)
    B, C = np.linalg.solve(D, cl.A3), cl.Cz @ D
    if np.linalg.eigvals(A).real.max() >= 0:
        return D
    n = A.shape[0]
    try:
        Wc = sla.solve_continuous_lyapunov(A, -(B @ B.T / np.linalg.norm(B) ** 2 + reg * np.eye(n)))
        Wo = sla.solve_continuous_lyapunov(
            A.T, -(C.T @ C / np.linalg.norm(C) ** 2 + reg * np.eye(n))
        )
        Lc = np.linalg.cholesky((Wc + Wc.T) / 2)
        Lo = np.linalg.cholesky((Wo + Wo.T) / 2)
        _, s, Vt = np.linalg.svd(Lo.T @ Lc)
        T = Lc @ Vt.T @ np.diag(s**-0.5)
    except (np.linalg.LinAlgError, ValueError):
        return D
    if not np.all(np.isfinite(T)):
        return D
    return D @ T


def eig_report_points(rho_bounds: tuple[float, float]) -> list[float]:
    """rho = lower bound, midpoint, 1 (the analysis report points)."""
    lo, hi = rho_bounds
    return sorted({float(lo), float((lo + hi) / 2), 1.0})


class Theorem1:
    """The Theorem-1 SDPs of one controller: a gamma minimization and a
    margin problem at fixed gamma (maximize t: every LMI holds with margin t).

    The margin problem is always feasible (t may be negative), so it never
    relies on the solver's infeasibility detection; gamma is certified when
    t > 0 and our own eigenvalue check of every LMI at the returned values
    passes.  Variables live in the coordinates of `_analysis_coordinates`.
    """

    BOUND = 1e6  # bound on the Lyapunov matrices in the margin problem (keeps it bounded)

    def __init__(
        self,
        controller: Controller,
        plant: QuarterCar,
        eps: float,
        Omega: np.ndarray | str | None,
        pts: list[float],
        net: Network,
    ) -> None:
        self.triggered = eps > 0
        sc = plant_scaling(plant)
        D = _analysis_coordinates(controller, plant, sc)  # theta = D thetabar
        Di = np.linalg.inv(D)
        Sy, Syi = np.diag(sc.sy), np.diag(1.0 / sc.sy)
        self.Syi = Syi
        self.sw = sc.sw
        n = NX + controller.nc
        self.n = n
        self.cls = []
        for r in pts:
            cl = closed_loop(controller, plant, r)
            self.cls.append(
                ClosedLoop(
                    r,
                    Di @ cl.A0 @ D,
                    Di @ cl.A1 @ D,
                    Di @ cl.A2 @ Sy,
                    Di @ cl.A3 * sc.sw,
                    cl.Cz @ D,
                    Syi @ cl.Xi @ D,
                )
            )
        self.tau_m, self.eta_M = net.tau_m, net.h + net.tau_M
        self.omega_mode = "given"
        self.Om0s: np.ndarray | None = None
        self.eps2 = eps**2
        if self.triggered:
            if isinstance(Omega, str):
                if Omega != "free":
                    raise InputError(f"Omega must be 'free', None or a 2x2 matrix, got {Omega!r}")
                self.omega_mode = "free"
            else:
                Om0 = controller.trigger.Omega if Omega is None else np.asarray(Omega, dtype=float)
                check_trigger(eps, Om0, NY)
                Om0s = Sy @ Om0 @ Sy
                self.Om0s = Om0s / np.linalg.norm(Om0s, 2)

    def _vars(self) -> dict[str, Any]:
        n = self.n
        v: dict[str, Any] = {
            k: cp.Variable((n, n), symmetric=True, name=k) for k in ("P", "Q1", "Q2", "R1", "R2")
        }
        v["S"] = cp.Variable((n, n), name="S")
        v["eps2"] = self.eps2
        if self.triggered:
            if self.omega_mode == "free":
                v["Omv"] = cp.Variable((NY, NY), symmetric=True, name="Omega")
                v["Om"] = v["Omv"]
            else:
                v["c"] = cp.Variable(name="c")
                v["Om"] = v["c"] * self.Om0s
        return v

    def _positives(self, v: dict[str, Any]) -> dict[str, Any]:
        """Expressions that must be > 0 (name -> expression)."""
        pos = {k: v[k] for k in ("P", "Q1", "Q2", "R1", "R2")}
        if self.triggered:
            pos["Omega"] = v["Om"] if self.omega_mode == "free" else v["c"]
        return pos

    def _lmis(self, v: dict[str, Any]) -> list[Any]:
        return [
            sym2(theorem1_matrix(cl, v, self.tau_m, self.eta_M, self.triggered, numeric=False))
            for cl in self.cls
        ]

    @staticmethod
    def _rs(v: dict[str, Any]) -> Any:
        return sym2(cp.bmat([[v["R2"], v["S"]], [v["S"].T, v["R2"]]]))

    def minimize(self, solver: str, verbose: bool) -> tuple[float | None, SolveInfo]:
        v = self._vars()
        v["g"] = cp.Variable(nonneg=True, name="gamma2")
        cons = [self._rs(v) >> 0]
        for e in self._positives(v).values():
            cons.append(e >> 0 if e.ndim == 2 else e >= 0)
        cons += [L << -LMI_MARGIN * np.eye(L.shape[0]) for L in self._lmis(v)]
        reg = ANALYSIS_REG * sum(cp.trace(v[k]) for k in ("P", "Q1", "Q2", "R1", "R2"))
        prob = cp.Problem(cp.Minimize(v["g"] + reg), cons)
        info = solve_sdp(prob, solver, verbose)
        g = v["g"].value if info.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) else None
        return (None if g is None else math.sqrt(max(float(g), 0.0)) / self.sw), info

    def margin(self, gamma: float, solver: str, verbose: bool) -> dict[str, Any]:
        """Maximize the margin t at fixed gamma; returns values, checks, solve info."""
        v = self._vars()
        v["g"] = (gamma * self.sw) ** 2
        t = cp.Variable(name="t")
        n = self.n
        cons = [self._rs(v) >> 0, t <= 1.0]
        # the "> 0" constraints only need to be strict, not to carry the full
        # margin: some have tiny natural scales (P on nearly unobservable
        # modes, Omega on a barely weighted output) that would cap t
        tp = POS_MARGIN_FRACTION * t
        for e in self._positives(v).values():
            if e.ndim == 2:
                cons += [e >> tp * np.eye(e.shape[0]), e << self.BOUND * np.eye(e.shape[0])]
            else:
                cons += [e >= tp, e <= self.BOUND]
        lmis = self._lmis(v)
        cons += [L << -t * np.eye(L.shape[0]) for L in lmis]
        prob = cp.Problem(cp.Maximize(t), cons)
        info = solve_sdp(prob, solver, verbose)
        out: dict[str, Any] = {"info": info, "t": None, "ok": False}
        if info.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or t.value is None:
            return out
        # our own check at the returned values (float64 eigenvalues)
        maxeig = [max_eig(np.asarray(L.value)) for L in lmis]
        mineig = {}
        for k, e in self._positives(v).items():
            val = np.atleast_2d(np.asarray(e.value, dtype=float))
            mineig[k] = float(np.linalg.eigvalsh((val + val.T) / 2).min())
        RS = np.asarray(self._rs(v).value)
        mineig["[R2 S; S' R2]"] = float(np.linalg.eigvalsh(RS).min())
        worst = min(min(-x for x in maxeig), min(x for k, x in mineig.items() if k[0] != "["))
        Om_si = None
        if self.triggered:
            Om_si = self.Syi @ np.atleast_2d(np.asarray(v["Om"].value)) @ self.Syi
        out.update(
            t=float(t.value),
            maxeig=maxeig,
            mineig=mineig,
            worst=float(worst),
            Omega=Om_si,
            ok=bool(worst > 0 and mineig["[R2 S; S' R2]"] > -1e-9 * n),
        )
        return out


def eig_report_points_str(rho_bounds: tuple[float, float]) -> list[str]:
    return [f"{r:g}" for r in eig_report_points(rho_bounds)]


def analyze(
    controller: Controller,
    plant: QuarterCar | None = None,
    eps: float | None = None,
    Omega: np.ndarray | str | None = None,
    rho_points: Sequence[float] | None = None,
    network: Network | None = None,
    solver: str = settings.SOLVER,
    verbose: bool = False,
    gamma_claim: float | None = None,
    rtol: float = 1e-3,
    progress: Progress | None = None,
) -> AnalysisResult:
    """Certify the H-infinity level of `controller` with Theorem 1 (eqs. 21-22).

    plant: defaults to the controller file's plant (else Table 1).
    eps: trigger threshold (1); default the controller's; 0 = time-triggered
        (the e row drops out).
    Omega: None = the controller's Omega up to a free positive scale (the
        trigger is invariant under Omega -> c Omega, so this certifies the
        trigger that actually runs); "free" = any symmetric Omega > 0 (a
        retuned trigger); or a (2, 2) array (SI, up to scale).
    rho_points: where the LMIs are imposed, with the closed loop of eq. 15 at
        that rho (controller interpolated by eq. 19, actuator F = rho).
        Default: the controller's vertices (the paper's Theorem 1: one LMI
        per vertex with F = F(rho_j)).  Passing interior points checks the
        interpolated controller, which the vertex LMIs do not cover because
        rho Df(rho) and Cf(rho) D1 rho Df(rho) are not affine in rho.
    network: (h, tau_m, tau_M) in s, default the controller's.
    gamma_claim: if given, the margin problem is solved at exactly this gamma
        first; certified then also requires gamma <= claim.
    rtol: relative accuracy of the certified gamma (bisection fallback).

    Method: minimize gamma^2 (one SDP); then certify: at gamma_c slightly
    above that minimum, maximize the common margin t of all LMIs and check
    the returned matrices with numpy eigenvalues.  If the minimization fails
    numerically, gamma is bisected on the margin problem instead.
    Returns an AnalysisResult; infeasibility is certified=False, not an error.
    """
    solver = check_solver(solver)
    say = progress or (lambda msg: None)
    plant, net, eps, pts = _analysis_inputs(controller, plant, network, eps, rho_points)
    t1 = Theorem1(controller, plant, eps, Omega, pts, net)
    eig_pts = eig_report_points(controller.rho_bounds)
    eigs = {f"{r:g}": list(delay_free_eigs(controller, plant, r)) for r in eig_pts}
    stable = {k: bool(max(z.real for z in e) < 0) for k, e in eigs.items()}
    name = controller.name
    solves: list[SolveInfo] = []

    def infeasible(msg: str, solve: SolveInfo | None, n_solves: int) -> AnalysisResult:
        return AnalysisResult(
            name, "infeasible", False, None, gamma_claim, eps, None, t1.omega_mode, pts,
            {}, {}, None, eigs, stable, solve, msg, n_solves,
        )  # fmt: skip

    # the constant delay tau_m is admissible: unstable there, skip the SDPs
    g_lo, unstable = _constant_delay_bound(controller, plant, pts, net)
    if unstable:
        return infeasible(unstable, None, 0)
    say(f"  lower bound: H-infinity norm with constant delay tau_m: {g_lo:.6g} {GAMMA_UNIT_TXT}")

    def attempt(gamma: float) -> dict[str, Any]:
        out = t1.margin(gamma, solver, verbose)
        solves.append(out["info"])
        say(
            f"  Theorem 1 margin at gamma = {gamma:.6g}: t = "
            + ("n/a" if out["t"] is None else f"{out['t']:.3e}")
            + f" ({out['info'].solver_status}, {out['info'].iterations} it, "
            f"{out['info'].solve_time_s:.2f} s)"
        )
        return out

    best, best_gamma, g_min = _search(
        t1, attempt, solves, solver, verbose, gamma_claim, rtol, g_lo, say
    )
    total = _total(solves, solver)
    if best is None:
        msg = (
            f"Theorem 1 LMIs (21) not satisfiable for {name!r} at rho = {pts} with any gamma "
            f"<= 1e6 (h = {net.h} s, tau in [{net.tau_m}, {net.tau_M}] s, eps = {eps}, "
            f"Omega {t1.omega_mode})"
        )
        return infeasible(msg, total, len(solves))
    assert best_gamma is not None  # set together with best
    info = best["info"]
    status = status_word(info.status)
    certified = status == "optimal" and best["ok"]
    if gamma_claim is not None:
        certified = certified and best_gamma <= gamma_claim * (1 + CHECK_TOL)
    total.status, total.solver_status = info.status, info.solver_status
    total.primal_residual, total.dual_residual = info.primal_residual, info.dual_residual
    msg = "" if status == "optimal" else f"final margin solve inaccurate ({info.solver_status})"
    return AnalysisResult(
        name,
        status,
        bool(certified),
        float(best_gamma),
        gamma_claim,
        eps,
        best["Omega"],
        t1.omega_mode,
        pts,
        {"Phi": best["maxeig"]},
        best["mineig"],
        best["worst"],
        eigs,
        stable,
        total,
        msg,
        len(solves),
        g_min,
    )


def _analysis_inputs(
    controller: Controller,
    plant: QuarterCar | None,
    network: Network | None,
    eps: float | None,
    rho_points: Sequence[float] | None,
) -> tuple[QuarterCar, Network, float, list[float]]:
    """analyze()'s inputs checked and defaulted from the controller: (plant, network,
    eps (1), rho points); InputError naming a bad one."""
    if plant is None:
        plant = QuarterCar(**controller.plant) if controller.plant else QuarterCar()
    net = controller.network if network is None else network
    check_network(net.h, net.tau_m, net.tau_M)
    eps = controller.trigger.eps if eps is None else float(eps)
    if not (math.isfinite(eps) and 0 <= eps):
        raise InputError(f"eps must be >= 0, got {eps}")
    pts = [v.rho for v in controller.vertices] if rho_points is None else list(rho_points)
    for r in pts:
        if not (math.isfinite(r) and 0 <= r <= 1):
            raise InputError(f"rho points must lie in [0, 1], got {r}")
    return plant, net, eps, pts


def _constant_delay_bound(
    controller: Controller, plant: QuarterCar, pts: list[float], net: Network
) -> tuple[float, str]:
    """A constant delay tau_m with every sample sent (e = 0) is admissible for Theorem 1,
    so its stability is necessary and its H-infinity norm is a lower bound on any
    certified gamma: (the largest norm over pts, "") or (_, why it cannot hold)."""
    g_lo = 0.0
    for r in pts:
        hn = closed_loop_hinf(closed_loop(controller, plant, r), net.tau_m or None)
        if not hn["stable"]:
            return g_lo, (
                f"Theorem 1 cannot hold for {controller.name!r}: the closed loop at rho = {r:g} "
                f"with the admissible constant delay tau_m = {net.tau_m} s is unstable "
                f"(max Re {hn['max_real_part']:.4g} 1/s)"
            )
        g_lo = max(g_lo, hn["hinf"])
    return g_lo, ""


def _search(
    t1: Theorem1,
    attempt: Callable[[float], dict[str, Any]],
    solves: list[SolveInfo],
    solver: str,
    verbose: bool,
    gamma_claim: float | None,
    rtol: float,
    g_lo: float,
    say: Progress,
) -> tuple[dict[str, Any] | None, float | None, float | None]:
    """The smallest gamma the margin problem accepts: the claim first (if any), then
    gamma^2 minimized and a few back-offs above it, else bisection from a feasible upper
    end.  (the accepted margin solve or None, its gamma, the minimized gamma or None)."""
    best: dict[str, Any] | None = None
    best_gamma: float | None = None
    g_min = None
    if gamma_claim is not None:
        out = attempt(gamma_claim)
        if out["ok"]:
            best, best_gamma = out, gamma_claim
    g_min, info_min = t1.minimize(solver, verbose)
    solves.append(info_min)
    say(
        "  Theorem 1 minimize gamma: "
        + ("failed" if g_min is None else f"gamma = {g_min:.6g}")
        + f" ({info_min.solver_status}, {info_min.iterations} it, {info_min.solve_time_s:.2f} s)"
    )
    if g_min is not None:
        # margins sit near the noise floor for ill-conditioned loops (t ~ 1e-7),
        # so a single rejection is not conclusive: try a few back-offs first
        for bo in (rtol / 10, rtol, 3 * rtol, 10 * rtol, 30 * rtol):
            gc = g_min * (1 + bo)
            if best_gamma is not None and gc >= best_gamma:
                break
            out = attempt(gc)
            if out["ok"]:
                best, best_gamma = out, gc
                break
    if best is None:
        # bisection on the margin problem: find a feasible upper end first
        lo = g_lo
        hi = max(g_min or 0.0, g_lo, 1.0) * 1.05
        while hi < 1e6:
            out = attempt(hi)
            if out["ok"]:
                best, best_gamma = out, hi
                break
            lo, hi = hi, hi * 4
        if best is not None:
            assert best_gamma is not None  # set together with best
            while best_gamma - lo > rtol * best_gamma:
                mid = math.sqrt(lo * best_gamma) if lo > 0 else best_gamma / 4
                if mid <= lo * (1 + 1e-9):
                    break
                out = attempt(mid)
                if out["ok"]:
                    best, best_gamma = out, mid
                else:
                    lo = mid
    return best, best_gamma, g_min


def _total(solves: list[SolveInfo], solver: str) -> SolveInfo:
    """One SolveInfo over every solve: the last one's status and sizes, iterations and
    time summed."""
    return SolveInfo(
        solver=solver,
        status=solves[-1].status,
        solver_status=solves[-1].solver_status,
        iterations=sum(s.iterations for s in solves),
        primal_residual=solves[-1].primal_residual,
        dual_residual=solves[-1].dual_residual,
        solve_time_s=sum(s.solve_time_s for s in solves),
        n_variables=solves[-1].n_variables,
        n_constraints=solves[-1].n_constraints,
        n_cone_rows=solves[-1].n_cone_rows,
        lmi_dims=solves[-1].lmi_dims,
    )
