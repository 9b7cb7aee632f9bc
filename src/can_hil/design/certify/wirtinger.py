"""Theorem 1 LMIs of a given controller: the closed loop at rho, its preconditioning,
and the Jensen (paper) or Wirtinger + reciprocally convex LMI blocks (`docs/comfort.md`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg as sla

from can_hil.control.controller import Controller
from can_hil.design.closed_loop import closed_loop
from can_hil.design.solver.lmiform import Term, _Lmi, _Vars
from can_hil.model.plant import QuarterCar

NY, NW = 2, 1

# =========================================================================== loop


@dataclass(frozen=True)
class Loop:
    """Closed-loop matrices (eq. 15) at one rho, in whatever units they are given."""

    rho: float
    A0: np.ndarray
    A1: np.ndarray
    A2: np.ndarray
    A3: np.ndarray
    Cz: np.ndarray
    Xi: np.ndarray

    def keys(self) -> tuple[str, ...]:
        return ("A0", "A1", "A2", "A3", "Cz", "Xi")

    def mats(self) -> list[np.ndarray]:
        return [getattr(self, k) for k in self.keys()]


def loop_at(
    ctrl: Controller, plant: QuarterCar, rho: float, Wz: np.ndarray | None = None, ww: float = 1.0
) -> Loop:
    """Eq. 15 at rho (``closed_loop``: controller interpolated as the ECU does,
    uf = rho u), with the performance output Wz z and the disturbance w = ww w_r
    (w_r in the reporting units).  SI model: Wz = I, ww = 1."""
    cl = closed_loop(ctrl, plant, rho)
    Cz = cl.Cz if Wz is None else np.asarray(Wz) @ cl.Cz
    return Loop(float(rho), cl.A0, cl.A1, cl.A2, cl.A3 * ww, Cz, cl.Xi)


def is_affine_in_rho(ctrl: Controller, plant: QuarterCar, rtol: float = 1e-9) -> tuple[bool, float]:
    """Are all closed-loop matrices affine in rho on [rho_min, rho_max]?

    Compares the loop at 7 interior rho with the linear interpolation of the
    two vertex loops (direct evaluation, no polynomial algebra).  Returns
    (affine, worst relative deviation)."""
    lo, hi = ctrl.rho_bounds
    rhos = [lo + s * (hi - lo) for s in np.linspace(0, 1, 9)[1:-1]]
    worst = _interp_deviation(ctrl, plant, lo, hi, rhos, lambda r: (r - lo) / (hi - lo))
    return worst <= rtol, worst


def _interp_deviation(
    ctrl: Controller,
    plant: QuarterCar,
    ra: float,
    rb: float,
    rhos: Sequence[float],
    s_of: Callable[[float], float],
) -> float:
    """Worst relative deviation of the loop at each rho from (1 - s) L(ra) + s L(rb),
    s = s_of(rho) (direct evaluation)."""
    La, Lb = loop_at(ctrl, plant, ra), loop_at(ctrl, plant, rb)
    worst = 0.0
    for r in rhos:
        s = s_of(float(r))
        Ls = loop_at(ctrl, plant, float(r))
        for a, b, c in zip(La.mats(), Lb.mats(), Ls.mats(), strict=True):
            scale = max(np.abs(a).max(), np.abs(b).max(), 1e-300)
            worst = max(worst, float(np.abs(c - ((1 - s) * a + s * b)).max() / scale))
    return worst


def scheduled_extremes(
    ctrl: Controller, plant: QuarterCar, rtol: float = 1e-9
) -> tuple[bool, float, tuple[float, float]]:
    """Is the loop affine in the scheduled gain g(rho) (`control.schedule`)?

    Compares the loop at 9 rho (the two where g is extreme among them) with the
    interpolation in g of the loops at the two rho where g is smallest and largest (direct
    evaluation).  Returns (affine in g, worst relative deviation, (rho at g_lo, rho at
    g_hi)); (False, inf, bounds) for a controller without a scalar schedule."""
    from can_hil.control.schedule import schedule

    sch = schedule(ctrl)
    lo, hi = ctrl.rho_bounds
    if sch is None:
        return False, math.inf, (lo, hi)
    glo, ghi, ra, rb = sch.g_range()
    if not ghi > glo:
        return False, math.inf, (lo, hi)
    rhos = [*np.linspace(lo, hi, 7), ra, rb]
    worst = _interp_deviation(ctrl, plant, ra, rb, rhos, lambda r: (sch.g(r) - glo) / (ghi - glo))
    return worst <= rtol, worst, (ra, rb)


# =========================================================================== preconditioning


@dataclass(frozen=True)
class _Precond:
    """theta = T thetabar, t = tc sbar, w = sw wbar, y = Ly ybar (internal coordinates).

    All four are computed from the data, never from unit conventions:
    * T: balanced coordinates of the delay-free loop (gramians summed over
      rho_min, mid, rho_max), after a diagonal pre-balancing that makes the
      regularization reg * I invariant to the units of each state;
    * tc = eta_M (delays become O(1));
    * sw = 1 / gamma_lo (the lower bound), so the internal gamma is ~1;
    * Ly: Ly' Omega0 Ly = I (the trigger weight becomes c I).
    The certificate is invariant under these changes of variables (congruence
    of every LMI); gamma_SI = gammabar / sw.
    """

    T: np.ndarray
    tc: float
    sw: float
    Ly: np.ndarray

    def loop(self, L: Loop) -> Loop:
        Ti = np.linalg.inv(self.T)
        tc = self.tc
        return Loop(
            L.rho,
            tc * Ti @ L.A0 @ self.T,
            tc * Ti @ L.A1 @ self.T,
            tc * Ti @ L.A2 @ self.Ly,
            tc * self.sw * Ti @ L.A3,
            L.Cz @ self.T,
            np.linalg.solve(self.Ly, L.Xi @ self.T),
        )


def _balancing(loops: Sequence[Loop], reg: float = 1e-6) -> np.ndarray:
    n = loops[0].A0.shape[0]
    Wc = np.zeros((n, n))
    Wo = np.zeros((n, n))
    for L in loops:
        A = L.A0 + L.A1
        mr = np.linalg.eigvals(A).real.max()
        if mr >= 0:  # unstable (only for diagnostics: such loops are refused first)
            A = A - (mr + 1e-3 * np.abs(np.linalg.eigvals(A)).max()) * np.eye(n)
        B, C = L.A3, L.Cz
        Wc += sla.solve_continuous_lyapunov(A, -B @ B.T / np.linalg.norm(B) ** 2)
        Wo += sla.solve_continuous_lyapunov(A.T, -C.T @ C / np.linalg.norm(C) ** 2)
    # diagonal pre-balancing: d_i^4 = Wc_ii / Wo_ii (removes the units of each state)
    dc, do = np.abs(np.diag(Wc)), np.abs(np.diag(Wo))
    tiny = 1e-300
    # floors: states (nearly) uncontrollable or unobservable must not get a zero scale
    dc = np.maximum(dc, 1e-12 * dc.max())
    do = np.maximum(do, 1e-12 * do.max())
    d = ((dc + tiny) / (do + tiny)) ** 0.25
    D = np.diag(d)
    Di = np.diag(1 / d)
    Wcb, Wob = Di @ Wc @ Di, D @ Wo @ D
    sc = math.sqrt(max(np.trace(Wcb), tiny) * max(np.trace(Wob), tiny)) / n
    Wcb = (Wcb + Wcb.T) / 2 + reg * sc * np.eye(n)
    Wob = (Wob + Wob.T) / 2 + reg * sc * np.eye(n)
    try:
        Lc = np.linalg.cholesky(Wcb)
        Lo = np.linalg.cholesky(Wob)
        _, s, Vt = np.linalg.svd(Lo.T @ Lc)
        T = Lc @ Vt.T @ np.diag(s**-0.5)
        if not np.all(np.isfinite(T)):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        T = np.eye(n)
    return D @ T


# =========================================================================== Theorem-1 LMIs


class _Blocks:
    """Row blocks of xi; E(name) is the selection matrix (k, N)."""

    def __init__(self, spec: list[tuple[str, int]]) -> None:
        self.names = [s for s, _ in spec]
        self.sizes = dict(spec)
        self.offs: dict[str, int] = {}
        o = 0
        for s, k in spec:
            self.offs[s] = o
            o += k
        self.N = o

    def E(self, name: str) -> np.ndarray:
        k = self.sizes[name]
        M = np.zeros((k, self.N))
        M[:, self.offs[name] : self.offs[name] + k] = np.eye(k)
        return M


def _variables(
    method: str, n: int, triggered: bool, omega_free: bool, gamma_fixed: bool, with_t: bool = True
) -> _Vars:
    X = _Vars()
    X.add("P", "sym", 3 * n if method == "wirtinger" else n)
    for k in ("Q1", "Q2", "R1", "R2"):
        X.add(k, "sym", n)
    if method == "wirtinger":
        X.add("X", "full", 2 * n)
    else:
        X.add("S", "full", n)
    if triggered:
        if omega_free:
            X.add("Om", "sym", NY)
        else:
            X.add("Om", "scalar", NY, np.eye(NY))
    if not gamma_fixed:
        X.add("g", "scalar", NW, np.eye(NW))
    if with_t:
        X.add("t", "scalar", 1, np.eye(1))  # margin (maximized, or fixed)
    return X


def theta_lmi(
    L: Loop,
    eta: float,
    tau_m: float,
    eta_M: float,
    eps2: float,
    triggered: bool,
    method: str,
    g_fixed: float | None = None,
) -> _Lmi:
    """The Theorem-1 matrix Theta(eta, rho) (Schur complement of the z, trigger and
    R columns done: linear in the decision variables for a given controller).

    Rows of xi: th0 = theta(t), th1 = theta(t-eta), th2 = theta(t-tau_m),
    th3 = theta(t-eta_M), [nu1, nu2, nu3 (Wirtinger: averages of theta over
    [t-tau_m, t], [t-eta, t-tau_m], [t-eta_M, t-eta])], [e], w.
    """
    n = L.A0.shape[0]
    spec = [("th0", n), ("th1", n), ("th2", n), ("th3", n)]
    if method == "wirtinger":
        spec += [("nu1", n), ("nu2", n), ("nu3", n)]
    if triggered:
        spec += [("e", NY)]
    spec += [("w", NW)]
    B = _Blocks(spec)
    E0, E1, E2, E3, Ew = (B.E(k) for k in ("th0", "th1", "th2", "th3", "w"))
    d = eta_M - tau_m
    Ad = L.A0 @ E0 + L.A1 @ E1 + L.A3 @ Ew  # dtheta/dt = Ad xi
    if triggered:
        Ee = B.E("e")
        Ad = Ad + L.A2 @ Ee
    C0 = E0.T @ L.Cz.T @ L.Cz @ E0  # z'z
    T: list[Term] = []
    if method == "wirtinger":
        E4, E5, E6 = B.E("nu1"), B.E("nu2"), B.E("nu3")
        # V1 = eta_a' P eta_a, eta_a = Pi1 xi, d(eta_a)/dt = Pi2 xi
        Pi1 = np.vstack([E0, tau_m * E4, (eta - tau_m) * E5 + (eta_M - eta) * E6])
        Pi2 = np.vstack([Ad, E0 - E2, E2 - E3])
        T.append((2.0, Pi1, "P", Pi2))
    else:
        T.append((2.0, E0, "P", Ad))
    # V2
    T += [(1.0, E0, "Q1", E0), (-1.0, E2, "Q1", E2), (1.0, E2, "Q2", E2), (-1.0, E3, "Q2", E3)]
    # V3: theta_dot' (tau_m^2 R1 + d^2 R2) theta_dot
    T += [(tau_m**2, Ad, "R1", Ad), (d**2, Ad, "R2", Ad)]
    if method == "wirtinger":
        # -tau_m int_{t-tau_m}^t R1  <=  -(th0-th2)' R1 (th0-th2) - 3 O0' R1 O0, O0 = th0+th2-2nu1
        O0 = E0 + E2 - 2 * E4
        T += [(-1.0, E0 - E2, "R1", E0 - E2), (-3.0, O0, "R1", O0)]
        # -d int_{t-eta_M}^{t-tau_m} R2 <= -[z1; z2]' [[R~, X], [X', R~]] [z1; z2]
        # z1 = [th2 - th1; th2 + th1 - 2 nu2],  z2 = [th1 - th3; th1 + th3 - 2 nu3],
        # R~ = diag(R2, 3 R2)
        a1, b1 = E2 - E1, E2 + E1 - 2 * E5
        a2, b2 = E1 - E3, E1 + E3 - 2 * E6
        T += [
            (-1.0, a1, "R2", a1),
            (-3.0, b1, "R2", b1),
            (-1.0, a2, "R2", a2),
            (-3.0, b2, "R2", b2),
        ]
        T.append((-2.0, np.vstack([a1, b1]), "X", np.vstack([a2, b2])))
    else:
        # Jensen (27) and the reciprocally convex bound (28) as in can_hil.lmi
        T.append((-1.0, E0 - E2, "R1", E0 - E2))
        z1, z2 = E1 - E3, E2 - E1
        T += [(-1.0, z1, "R2", z1), (-1.0, z2, "R2", z2), (2.0, z1, "S", z2)]
    # H-infinity: -gamma^2 w'w
    if g_fixed is None:
        T.append((-1.0, Ew, "g", Ew))
    else:
        C0 = C0 - g_fixed * Ew.T @ Ew
    if triggered:
        Et = L.Xi @ E1 + Ee  # y~ = e + y(t - eta)
        T += [(eps2, Et, "Om", Et), (-1.0, Ee, "Om", Ee)]
    return _Lmi(f"Theta(rho={L.rho:.6g}, eta={eta:.6g})", B.N, C0, T, "neg", L.rho, eta)


def positivity_lmis(method: str, n: int, triggered: bool) -> list[_Lmi]:
    out = []
    names = ["P", "Q1", "Q2", "R1", "R2"] + (["Om"] if triggered else [])
    for k in names:
        kk = {"P": 3 * n if method == "wirtinger" else n, "Om": NY}.get(k, n)
        I = np.eye(kk)
        out.append(_Lmi(k, kk, np.zeros((kk, kk)), [(1.0, I, k, I)], "pos"))
    if method == "wirtinger":
        B = _Blocks([("u1", n), ("u2", n), ("u3", n), ("u4", n)])
        U = [B.E(k) for k in ("u1", "u2", "u3", "u4")]
        T: list[Term] = [
            (1.0, U[0], "R2", U[0]),
            (3.0, U[1], "R2", U[1]),
            (1.0, U[2], "R2", U[2]),
            (3.0, U[3], "R2", U[3]),
            (2.0, np.vstack([U[0], U[1]]), "X", np.vstack([U[2], U[3]])),
        ]
        out.append(_Lmi("[R~ X; X' R~]", 4 * n, np.zeros((4 * n, 4 * n)), T, "rcc"))
    else:
        B = _Blocks([("u1", n), ("u2", n)])
        U1, U2 = B.E("u1"), B.E("u2")
        T = [(1.0, U1, "R2", U1), (1.0, U2, "R2", U2), (2.0, U1, "S", U2)]
        out.append(_Lmi("[R2 S; S' R2]", 2 * n, np.zeros((2 * n, 2 * n)), T, "rcc"))
    return out
