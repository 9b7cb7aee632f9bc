"""H-infinity references.

The continuous-time H-infinity optimum for the nominal plant with y measured
directly (Gahinet-Apkarian LMIs), and the H-infinity norms (frequency sweep,
w -> z) of the passive suspension and of closed loops, delay-free and with a
fixed delay.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import cvxpy as cp
import numpy as np
from scipy import linalg as sla

from can_hil.control.controller import (
    Controller,
)
from can_hil.design import settings
from can_hil.design.closed_loop import ClosedLoop, closed_loop, si_plant
from can_hil.design.pade import delayed_max_real
from can_hil.design.solver.sdp import (
    LMI_MARGIN,
    NW,
    NY,
    NZ,
    check_solver,
    plant_scaling,
    solve_sdp,
    status_word,
    sym2,
)
from can_hil.model.plant import QuarterCar

# --------------------------------------------------------------------------- H-infinity references


def _peak_gain(
    G: Callable[[float], np.ndarray], w_lo: float = 1e-2, w_hi: float = 1e4
) -> tuple[float, float]:
    """max over w of sigma_max(G(j w)): log sweep, then a local refinement.

    Returns (peak gain, w at the peak in rad/s)."""
    ws = np.logspace(math.log10(w_lo), math.log10(w_hi), 4000)
    vals = np.array([np.linalg.norm(G(w), 2) for w in ws])
    k = int(np.argmax(vals))
    lo, hi = ws[max(k - 1, 0)], ws[min(k + 1, len(ws) - 1)]
    for _ in range(3):  # refine on finer local grids
        loc = np.linspace(lo, hi, 200)
        lv = np.array([np.linalg.norm(G(w), 2) for w in loc])
        j = int(np.argmax(lv))
        lo, hi = loc[max(j - 1, 0)], loc[min(j + 1, len(loc) - 1)]
    return float(lv[j]), float(loc[j])


def closed_loop_hinf(cl: ClosedLoop, tau: float | None = None) -> dict[str, Any]:
    """H-infinity norm w -> z ((m/s^2 or m) per (m/s)) of one closed loop.

    tau None: delay-free (A0 + A1); tau: constant delay on theta(t - eta),
    exact e^{-j w tau} in the sweep, stability from a Pade(6) model."""
    if tau is None:
        A = cl.delay_free
        stab = float(np.linalg.eigvals(A).real.max())

        def G(w: float) -> np.ndarray:
            return cl.Cz @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, cl.A3)

    else:
        stab = delayed_max_real(cl, tau)
        n = cl.A0.shape[0]

        def G(w: float) -> np.ndarray:
            M = 1j * w * np.eye(n) - cl.A0 - cl.A1 * np.exp(-1j * w * tau)
            return cl.Cz @ np.linalg.solve(M, cl.A3)

    if not stab < 0:
        return {"stable": False, "max_real_part": stab, "hinf": None, "w_peak_rad_s": None}
    peak, wp = _peak_gain(G)
    return {"stable": True, "max_real_part": stab, "hinf": peak, "w_peak_rad_s": wp}


def hinf_lower_bound(
    plant: QuarterCar | None = None, solver: str = settings.SOLVER
) -> dict[str, Any]:
    """Continuous-time H-infinity optimum for the nominal plant (rho = 1), y
    measured directly: no sampling, trigger or delay, any LTI controller.

    Gahinet-Apkarian LMIs (no regularity assumptions, so the singular
    D21 = 0 -- noise-free measurements -- is fine; the optimum is then an
    infimum):  N_R' [[AR + RA', R Cz', B1], [Cz R, -g I, 0], [B1', 0, -g I]] N_R < 0,
    N_S' [[A'S + SA, S B1, Cz'], [B1'S, -g I, 0], [Cz, 0, -g I]] N_S < 0,
    [[R, I], [I, S]] >= 0, N_R = ker [B', Dz'], N_S = ker [Cy, 0];
    the known D1 u feedthrough of y does not matter.  Returns gamma (SI).
    """
    plant = QuarterCar() if plant is None else plant
    solver = check_solver(solver)
    sc = plant_scaling(plant)
    pm = sc.plant(plant)
    A, B, B1, Cy, Cz, Dz = (pm[k] for k in ("A", "B", "B1", "Cy", "Cz", "Dz"))
    n = A.shape[0]
    NR = sla.null_space(np.hstack([B.T, Dz.T]))  # (n + nz, k)
    NS = sla.null_space(np.hstack([Cy, np.zeros((NY, NW))]))  # (n + nw, k)
    R = cp.Variable((n, n), symmetric=True)
    S = cp.Variable((n, n), symmetric=True)
    g = cp.Variable(nonneg=True)
    M1 = cp.bmat(
        [
            [A @ R + R @ A.T, R @ Cz.T, B1],
            [Cz @ R, -g * np.eye(NZ), np.zeros((NZ, NW))],
            [B1.T, np.zeros((NW, NZ)), -g * np.eye(NW)],
        ]
    )
    M2 = cp.bmat(
        [
            [A.T @ S + S @ A, S @ B1, Cz.T],
            [B1.T @ S, -g * np.eye(NW), np.zeros((NW, NZ))],
            [Cz, np.zeros((NZ, NW)), -g * np.eye(NZ)],
        ]
    )
    O1 = sla.block_diag(NR, np.eye(NW))
    O2 = sla.block_diag(NS, np.eye(NZ))
    m = LMI_MARGIN
    cons = [
        sym2(O1.T @ M1 @ O1) << -m * np.eye(O1.shape[1]),
        sym2(O2.T @ M2 @ O2) << -m * np.eye(O2.shape[1]),
        sym2(cp.bmat([[R, np.eye(n)], [np.eye(n), S]])) >> 0,
    ]
    prob = cp.Problem(cp.Minimize(g), cons)
    info = solve_sdp(prob, solver)
    gam = None if g.value is None else float(g.value) / sc.sw
    return {"gamma": gam, "status": status_word(info.status), "solve": info.to_dict()}


def hinf_references(
    plant: QuarterCar | None = None,
    controllers: dict[str, Controller] | None = None,
    rho: float = 1.0,
    taus: Sequence[float] | None = None,
    solver: str = settings.SOLVER,
) -> dict[str, Any]:
    """Reference H-infinity figures, all w = dzr/dt (m/s) -> z = [zs'' (m/s^2), zs - zu (m)].

    - lower_bound: continuous-time optimum, nominal plant, y measured directly
      (`hinf_lower_bound`): no controller of any structure, with any network,
      can certify less;
    - passive: the suspension alone (u = 0);
    - per controller: the closed loop at actuator effectiveness rho, delay-free
      and with each constant delay in taus (s; default: tau_m, the middle of
      [tau_m, h + tau_M] and h + tau_M of that controller).  Constant delays in
      [tau_m, h + tau_M] with every sample sent are admissible for Theorem 1,
      so these norms can never exceed a Theorem-1 certified gamma.
    """
    plant = QuarterCar() if plant is None else plant
    pm = si_plant(plant)
    A, B1, Cz = pm["A"], pm["B1"], pm["Cz"]
    n = A.shape[0]
    peak, wp = _peak_gain(lambda w: Cz @ np.linalg.solve(1j * w * np.eye(n) - A, B1))
    # tyre-hop invariant point: at w1 = sqrt(kt/mu) the force between the masses
    # hardly moves the body (exactly not when ct = 0), so |G(j w1)| is the floor
    # for any controller with bounded gain
    w1 = math.sqrt(plant.kt / plant.mu)
    Gw1 = Cz @ np.linalg.solve(1j * w1 * np.eye(n) - A, B1)
    Gu1 = Cz @ np.linalg.solve(1j * w1 * np.eye(n) - A, pm["B"]) + pm["Dz"]
    out: dict[str, Any] = {
        "units": "gain from dzr/dt (m/s) to [zs'' (m/s^2), zs - zu (m)]",
        "lower_bound": hinf_lower_bound(plant, solver),
        "passive": {"hinf": peak, "w_peak_rad_s": wp},
        "invariant_point": {
            "w_rad_s": w1,
            "passive_gain": float(np.linalg.norm(Gw1, 2)),
            "force_to_accel_m_s2_per_N": float(abs(Gu1[0, 0])),
        },
        "rho": rho,
        "controllers": {},
    }
    for name, ctrl in (controllers or {}).items():
        net = ctrl.network
        ts = (
            list(taus)
            if taus is not None
            else [net.tau_m, (net.tau_m + net.h + net.tau_M) / 2, net.h + net.tau_M]
        )
        cl = closed_loop(ctrl, plant, rho)
        entry = {"delay_free": closed_loop_hinf(cl, None), "gamma_file": ctrl.gamma}
        entry["delayed"] = {f"{t:g}": closed_loop_hinf(cl, t) for t in ts}
        out["controllers"][name] = entry
    return out
