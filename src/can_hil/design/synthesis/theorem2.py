"""Theorem 2 (eqs. 37-38): the synthesis LMIs and the controller recovery.

The congruence (43) with J1 = [[X, I], [I - YX, 0]], J2 = [[I, Y], [0, I]]
(N = I, Remark 3), the Lemma-2 bounds (44) and the recovery (48).  The bounds
(44) are first-order (tangent) upper bounds of concave terms; `Centers` holds
the tangent points (the paper's first, later the previous solution).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from can_hil.design.certify.theorem1 import theorem1_matrix
from can_hil.design.closed_loop import loop_of_gains
from can_hil.design.solver.sdp import (
    LMI_MARGIN,
    NU,
    NW,
    NX,
    NY,
    NZ,
    DesignError,
    SolveInfo,
    delay_blocks,
    max_eig,
    solve_sdp,
    sym,
    sym2,
)

# --------------------------------------------------------------------------- Theorem 2


@dataclass
class Centers:
    """Tangent points of the Lemma-2 bounds (44), in scaled coordinates.

    -eps~^2 T Omega^{-1} T <= Omega - 2 eps~ T            (tight at Omega = eps~ T)
    -Z R~^{-1} Z <= G' R~ G - G' Z - Z G                  (tight at G = R~^{-1} Z)
    The paper's choice is T = I (in SI output units, i.e. T = diag(sy)^2 here)
    and G1 = G2 = I.
    """

    T: np.ndarray  # (2, 2)
    G1: np.ndarray  # (8, 8)
    G2: np.ndarray  # (8, 8)


class Theorem2:
    """The Theorem-2 SDP (eqs. 37-38) in scaled coordinates, for given centers."""

    def __init__(
        self,
        pm: dict[str, np.ndarray],
        vertices: list[float],
        h: float,
        tau_m: float,
        tau_M: float,
        eps_min: float,
        triggered: bool,
        sy: np.ndarray,
        shared_output: bool = False,
    ) -> None:
        self.pm, self.vertices, self.sy = pm, vertices, sy
        self.tau_m, self.eta_M = tau_m, h + tau_M
        self.eps_min, self.triggered = eps_min, triggered
        # shared_output: one W1 (Df) and one W2 (Cf) for all vertices, so the
        # interpolated controller's closed loop is affine in rho (docs/lmi.md)
        self.shared_output = shared_output

    def build(
        self, c: Centers, gamma: float | None = None, bound: float = 1e4
    ) -> tuple[cp.Problem, dict[str, Any], list[Any], dict[str, Any]]:
        """gamma None: minimize gamma^2.  gamma given: the margin problem --
        maximize t with every LMI holding with margin t at this gamma (a
        back-off from the optimum that yields a strictly feasible,
        better-conditioned point for the controller recovery)."""
        pm = self.pm
        A, B, B1, Cy, Dy, Cz, Dz = (pm[k] for k in ("A", "B", "B1", "Cy", "Dy", "Cz", "Dz"))
        nx, n = NX, 2 * NX
        trig = self.triggered
        I4, I8 = np.eye(nx), np.eye(n)
        v: dict[str, Any] = {
            "X": cp.Variable((nx, nx), symmetric=True, name="X"),
            "Y": cp.Variable((nx, nx), symmetric=True, name="Y"),
            "S": cp.Variable((n, n), name="S~"),
            "g": cp.Variable(nonneg=True, name="gamma2") if gamma is None else gamma**2,
        }
        t = cp.Variable(name="t") if gamma is not None else None
        v["t"] = t
        for k in ("Q1", "Q2", "R1", "R2"):
            v[k] = cp.Variable((n, n), symmetric=True, name=k + "~")
        if trig:
            v["Om"] = cp.Variable((NY, NY), symmetric=True, name="Omega")
            v["et"] = cp.Variable(nonneg=True, name="eps~")
        X, Y, S, Q1, Q2, R1, R2 = (v[k] for k in ("X", "Y", "S", "Q1", "Q2", "R1", "R2"))
        Z = sym2(cp.bmat([[X, I4], [I4, Y]]))
        m = LMI_MARGIN if t is None else t
        cons: list[Any] = [Z >> m * I8]
        if t is not None:
            cons += [t <= 1.0, Z << bound * I8]
            cons += [v[k] << bound * I8 for k in ("Q1", "Q2", "R1", "R2")]
        pos = {"Z": Z}
        for k in ("Q1", "Q2", "R1", "R2"):
            cons.append(v[k] >> m * I8)
            pos[k + "~"] = v[k]
        RS = sym2(cp.bmat([[R2, S], [S.T, R2]]))
        cons.append(RS >> 0)
        if trig:
            cons += [v["Om"] >> m * np.eye(NY), v["et"] <= 1.0 / self.eps_min]
            if t is not None:
                cons.append(v["Om"] << bound * np.eye(NY))
            pos["Omega"] = v["Om"]
        d = self.eta_M - self.tau_m
        tm = self.tau_m
        lmis = []
        W1s = cp.Variable((NU, nx), name="W1") if self.shared_output else None
        W2s = cp.Variable((nx, NY), name="W2") if self.shared_output else None
        for j, rho in enumerate(self.vertices):
            W1 = W1s if W1s is not None else cp.Variable((NU, nx), name=f"W1_{j}")
            W2 = W2s if W2s is not None else cp.Variable((nx, NY), name=f"W2_{j}")
            W3 = cp.Variable((nx, nx), name=f"W3_{j}")
            W4 = cp.Variable((nx, nx), name=f"W4_{j}")
            v[f"W{j}"] = (W1, W2, W3, W4)
            psi0 = cp.bmat([[A @ X + B * rho @ W1, A], [W4, Y @ A]])
            psi2 = cp.bmat([[np.zeros((nx, nx)), np.zeros((nx, nx))], [W3, W2 @ Cy]])
            psi3 = cp.bmat([[np.zeros((nx, NY))], [W2]])
            psi4 = cp.bmat([[B1], [Y @ B1]])
            psi9 = cp.bmat([[X @ Cz.T + W1.T * rho @ Dz.T], [Cz.T]])
            psi10 = cp.bmat([[X @ Cy.T + W1.T * rho @ Dy.T], [Cy.T]])
            ie = 4
            iw = 5 if trig else 4
            sizes = [n, n, n, n] + ([NY] if trig else []) + [NW, NZ]
            iz = iw + 1
            b: dict[tuple[int, int], Any] = {
                (0, 0): psi0 + psi0.T + Q1 - R1,
                (0, 1): psi2,
                (0, iw): psi4,
                **delay_blocks(Q1, Q2, R1, R2, S, v["g"], iw),
                (0, iz): psi9,
                (iz, iz): -np.eye(NZ),
            }
            if trig:
                b[(0, ie)] = psi3
                b[(ie, ie)] = -v["Om"]
                sizes.append(NY)
                it = len(sizes) - 1
                b[(1, it)] = psi10 @ c.T
                b[(ie, it)] = c.T
                b[(it, it)] = v["Om"] - 2 * v["et"] * c.T
            for coef, R, G in ((tm, R1, c.G1), (d, R2, c.G2)):
                sizes.append(n)
                ic = len(sizes) - 1
                if coef != 0.0:
                    b[(0, ic)] = coef * psi0.T
                    b[(1, ic)] = coef * psi2.T
                    if trig:
                        b[(ie, ic)] = coef * psi3.T
                    b[(iw, ic)] = coef * psi4.T
                b[(ic, ic)] = G.T @ R @ G - G.T @ Z - Z @ G
            Psi = sym2(sym(sizes, b))
            lmis.append(Psi)
            cons.append(Psi << -m * np.eye(Psi.shape[0]))
        obj = cp.Minimize(v["g"]) if t is None else cp.Maximize(t)
        return cp.Problem(obj, cons), v, lmis, {**pos, "[R2~ S~; S~' R2~]": RS}

    def initial_centers(self, sy: np.ndarray) -> Centers:
        n = 2 * NX
        return Centers(np.diag(sy**2), np.eye(n), np.eye(n))

    @staticmethod
    def next_centers(v: dict[str, Any], triggered: bool, old: Centers) -> Centers:
        X, Y = v["X"].value, v["Y"].value
        Z = np.block([[X, np.eye(NX)], [np.eye(NX), Y]])
        Z = (Z + Z.T) / 2
        G1 = np.linalg.solve(v["R1"].value, Z)
        G2 = np.linalg.solve(v["R2"].value, Z)
        T = old.T
        if triggered:
            Om = v["Om"].value
            T = (Om + Om.T) / 2 / float(v["et"].value)
        return Centers(T, G1, G2)


def recover(
    pm: dict[str, np.ndarray], v: dict[str, Any], vertices: list[float]
) -> list[tuple[np.ndarray, ...]]:
    """Eq. 48 (N = I): controller matrices per vertex, scaled coordinates."""
    X, Y = v["X"].value, v["Y"].value
    A, B, Cy, Dy = pm["A"], pm["B"], pm["Cy"], pm["Dy"]
    M = np.eye(NX) - Y @ X
    out: list[tuple[np.ndarray, ...]] = []
    for j, rho in enumerate(vertices):
        W1, W2, W3, W4 = (w.value for w in v[f"W{j}"])
        Af = np.linalg.solve(M.T, (W4 - Y @ A @ X - Y @ B * rho @ W1).T).T
        Bf = np.linalg.solve(M.T, (W3 - W2 @ Cy @ X - W2 @ Dy * rho @ W1).T).T
        Cf = W2.copy()
        Df = np.linalg.solve(M.T, W1.T).T
        out.append((Af, Bf, Cf, Df))
    return out


def implied_theorem1(
    pm: dict[str, np.ndarray],
    v: dict[str, Any],
    gains: list[tuple[np.ndarray, ...]],
    vertices: list[float],
    tau_m: float,
    eta_M: float,
    triggered: bool,
) -> list[float]:
    """Max eigenvalue of Theta_j (Theorem 1, exact) at the P, Q, R, S implied by
    the Theorem-2 solution through eqs. 39-43 -- a check of the derivation.

    P = [[Y, I], [I, (Y - X^{-1})^{-1}]], J1 = [[X, I], [I - YX, 0]],
    Q_i = J1^{-T} Q~_i J1^{-1} (same for R_i, S), eps = 1/eps~.
    """
    X, Y = v["X"].value, v["Y"].value
    I4 = np.eye(NX)
    Y1 = np.linalg.inv(Y - np.linalg.inv(X))
    P = np.block([[Y, I4], [I4, Y1]])
    J1 = np.block([[X, I4], [I4 - Y @ X, np.zeros((NX, NX))]])
    J1i = np.linalg.inv(J1)
    num: dict[str, Any] = {"P": (P + P.T) / 2}
    for k in ("Q1", "Q2", "R1", "R2", "S"):
        num[k] = J1i.T @ v[k].value @ J1i
    g = v["g"]
    num["g"] = float(g.value) if hasattr(g, "value") else float(g)
    if triggered:
        num["Om"] = v["Om"].value
        num["eps2"] = 1.0 / float(v["et"].value) ** 2
    out = []
    for rho, (Af, Bf, Cf, Df) in zip(vertices, gains, strict=True):
        cl = loop_of_gains(pm, Af, Bf, Cf, Df, rho)
        out.append(max_eig(theorem1_matrix(cl, num, tau_m, eta_M, triggered, numeric=True)))
    return out


def margin_ok(lmis: list[Any], pos: dict[str, Any]) -> bool:
    """Every Psi_j < 0 and every '> 0' constraint > 0 at the returned values (numpy)."""
    try:
        if max(max_eig(np.asarray(L.value)) for L in lmis) >= 0:
            return False
        for k, e in pos.items():
            lam = float(np.linalg.eigvalsh(np.atleast_2d(np.asarray(e.value))).min())
            if lam <= (-1e-9 if k.startswith("[") else 0.0):
                return False
    except (TypeError, ValueError, np.linalg.LinAlgError):
        return False
    return True


def diagnose_failure(
    st: str,
    info: SolveInfo,
    t2: Theorem2,
    solver: str,
    rho_bounds: tuple[float, float],
    h: float,
    tau_m: float,
    tau_M: float,
    eps_min: float,
    trig: bool,
    prefix: str = "",
) -> DesignError:
    """Name the constraint set that fails and what to relax (diagnostic re-solves)."""
    what = f"{prefix}Theorem 2 LMIs (37) at rho = {t2.vertices}"
    if info.status == cp.INFEASIBLE_INACCURATE:
        st = "infeasible"  # "almost infeasible": diagnose it like an infeasible one
    if st == "inaccurate":
        return DesignError(
            f"{what}: solver {solver} only reached '{info.solver_status}' (inaccurate); "
            "not using it. Try --solver SCS, or relax the problem (smaller tau_M or eps_min)",
            "inaccurate",
            "theorem2",
        )
    if st != "infeasible":
        return DesignError(
            f"{what}: solver {solver} failed ({info.solver_status}). Try --solver SCS, or "
            "relax the problem (smaller tau_M or eps_min, narrower rho bounds)",
            "solver_error",
            "theorem2",
        )
    # which part makes it infeasible?
    eta = h + tau_M
    sy = t2.sy

    def feasible(t: Theorem2) -> bool:
        prob, *_ = t.build(t.initial_centers(sy))
        i = solve_sdp(prob, solver)
        return i.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)

    if trig:
        tt = Theorem2(t2.pm, t2.vertices, h, tau_m, tau_M, eps_min, False, t2.sy, t2.shared_output)
        if feasible(tt):
            return DesignError(
                f"{what} infeasible with the trigger constraint eps >= eps_min = {eps_min:g} "
                "(the same problem time-triggered is feasible): lower eps_min (it must be < 1; "
                "the paper uses 0.5) or use time-triggered",
                "infeasible",
                "trigger",
            )

    def tt_scaled(k: float) -> Theorem2:
        return Theorem2(
            t2.pm, t2.vertices, h * k, tau_m * k, tau_M * k, eps_min, False, sy, t2.shared_output
        )

    k_tiny = min(1.0, 1e-3 / eta)  # h + tau_M scaled down to 1 ms
    if k_tiny < 1.0 and feasible(tt_scaled(k_tiny)):
        lo_k, hi_k = k_tiny, 1.0  # feasible, infeasible: bisect (log scale) for the limit
        for _ in range(6):
            mid = math.sqrt(lo_k * hi_k)
            lo_k, hi_k = (mid, hi_k) if feasible(tt_scaled(mid)) else (lo_k, mid)
        return DesignError(
            f"{what} infeasible for the delay bound h + tau_M = {eta * 1e3:g} ms: even "
            f"time-triggered, scaling h, tau_m, tau_M together, it is feasible only up to "
            f"h + tau_M ~ {lo_k * eta * 1e3:.3g} ms; reduce tau_M and/or h",
            "infeasible",
            "delay",
        )
    return DesignError(
        f"{what} infeasible even time-triggered with h + tau_M = 1 ms: the plant/polytope "
        f"itself is the obstacle; narrow the rho bounds {list(rho_bounds)} (raise rho_min) "
        "or check the plant parameters",
        "infeasible",
        "polytope",
    )
