"""Comfort-weighted design of the retarded DOFC (`can-hil design --objective comfort`).

design(plant, weights, limits, eps, Omega) -> (Controller, log); docs/comfort.md.

1. Generalized plant: quarter car (`model.plant.state_space`, Table 1) + ISO 2631-1 Wk on
   zs'' (`sim.wk`, a-v transition and upward step without the 0.4/100 Hz band limits:
   4 states) + a Pade model (order 2) of a nominal data age tau on both measurements, so
   y_meas(t) ~ y(t - tau).  Cost E[a_w^2 + q_a zs''^2 + q_v zs'^2 + q_d (zs-zu)^2
   + q_t (zu-zr)^2 + r uf^2], road rate w white (ISO 8608 roads have a white road rate),
   sensor noise intensities (r_a, r_d) as the robustness knob.
2. H2 (LQG) controller from two Riccati equations (16 states), strictly proper.
3. Square-root balanced truncation to the product's 4 controller states, then the
   reduced-order H2 refinement: all 28 entries of (Ar, Br, Cr) re-optimized (Nelder-Mead)
   for the same closed-loop H2 cost (10 % of the sensor noise kept), from the truncation.
4. DOFC: Af = Ar, Bf = 0, Cf = Br, Df(rho_j) = Cr (a + b rho_j) at the two vertices,
   (a, b) the least-squares fit of rho (a + b rho) = 1 on [0.3, 0.9] (the delivered force
   rho Df(rho) xt stays near the designed uf; 1/rho is not affine, the ECU interpolates).
5. Limits, checked with the product simulator (which does not saturate the force): max |uf|
   on the bump (seeds 0, 1) and ISO 8608 class C at 80 km/h (seeds 0, 1) <= margin *
   force limit; on the bump seeds also max deflection < zmax and max tyre load < the limit
   (not on class C: there the passive suspension itself exceeds tyre load 1).  r is raised
   x1.4 per round until all hold; after `max_rounds` the binding limit is named.

Units SI: N, m, m/s, m/s^2, s.  No gamma is claimed here: the caller certifies the
result (`design.certify.certificate`) and records the certificate's scope and gamma in the file.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from scipy import signal
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov, svd
from scipy.optimize import minimize

from can_hil.control.controller import Controller, Network, Trigger, Vertex
from can_hil.design.pade import pade_coefficients
from can_hil.errors import InputError
from can_hil.model.plant import ZMAX, QuarterCar, state_space
from can_hil.sim import wk

Mats = tuple[np.ndarray, ...]


@dataclass(frozen=True)
class H2Weights:
    """Comfort cost weights (SI).  Defaults: the certified default controller's
    (`controllers/comfort-certified.json`; chosen offline by Nelder-Mead on simulator
    measurements, controllers/README.md)."""

    q_a: float = 2.5835491785579116e-3  # 1/(m/s^2)^2, unweighted body acceleration
    q_v: float = 156.74262010383373  # 1/(m/s)^2, body velocity (skyhook-like)
    q_d: float = 4.6056629522240727e-4  # 1/m^2, suspension deflection
    q_t: float = 3.857919990271525e-3  # 1/m^2, tyre deflection
    r: float = 3.2372310716932425e-06  # 1/N^2, delivered force
    r_a: float = 1037.8799518796868  # (m/s^2)^2 s, accelerometer noise intensity
    r_d: float = 3.276707414713089e-3  # m^2 s, deflection-sensor noise intensity
    tau: float = 0.05181291691123637  # s, nominal data age (Pade)
    pade_order: int = 2
    order: int = 4  # controller states (the product's DOFC has 4)
    refine: bool = True  # reduced-order H2 refinement after balanced truncation
    refine_noise: float = 0.1  # sensor-noise share kept in the refinement cost
    rho_nom: float = 0.0  # > 0: no rho schedule, Df = Cr / rho_nom at both vertices
    slow_sigma: float = 0.0  # > 0: append the slow tail state (1/s), see add_slow
    slow_k: float = 5000.0  # N/m, its force gain (scheduled like Df)


@dataclass(frozen=True)
class Limits:
    uf_max: float = 3000.0  # N, actuator force limit
    zmax: float = ZMAX  # m, suspension travel (section 5.1)
    tyre_max: float = 1.0  # 1, normalized tyre load kt (zu - zr) / ((ms + mu) g)
    margin: float = 0.85  # the check scenarios' force peak must stay below margin * uf_max
    max_rounds: int = 12


def generalized_plant(p: QuarterCar, w: H2Weights) -> Mats:
    """(Ag, Bu, Bd, Cm, Dm, Cz, Dz): states [x (4), Wk (4), Pade(y1), Pade(y2)]."""
    A, B, B1, C1, D1 = state_space(p)
    Aw, Bw, Cw, _ = wk.wk_ss(band_limited=False)
    nw = Aw.shape[0]
    if w.tau > 0:
        Ap, Bp, Cp, Dp = signal.tf2ss(*pade_coefficients(w.tau, w.pade_order))
    else:
        Ap, Bp, Cp, Dp = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    npd = Ap.shape[0]
    n = 4 + nw + 2 * npd
    Ag, Bu, Bd = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((n, 1))
    Ag[:4, :4], Bu[:4], Bd[:4] = A, B, B1
    sw = slice(4, 4 + nw)
    Ag[sw, sw], Ag[sw, :4], Bu[sw] = Aw, Bw @ C1[0:1], Bw * D1[0, 0]
    Cm, Dm = np.zeros((2, n)), np.zeros((2, 1))
    for i in range(2):
        s = slice(4 + nw + i * npd, 4 + nw + (i + 1) * npd)
        Ag[s, s], Ag[s, :4], Bu[s] = Ap, Bp @ C1[i : i + 1], Bp * D1[i, 0]
        Cm[i, s], Cm[i, :4], Dm[i] = Cp[0], Dp[0, 0] * C1[i], Dp[0, 0] * D1[i, 0]
    Cz, Dz = np.zeros((5, n)), np.zeros((5, 1))
    Cz[0, sw] = Cw[0]
    Cz[1, 0], Cz[2, 1] = math.sqrt(w.q_d), math.sqrt(w.q_t)
    Cz[3, :4], Dz[3, 0] = math.sqrt(w.q_a) * C1[0], math.sqrt(w.q_a) * D1[0, 0]
    Cz[4, 2] = math.sqrt(w.q_v)
    return Ag, Bu, Bd, Cm, Dm, Cz, Dz


def h2_controller(p: QuarterCar, w: H2Weights) -> Mats:
    """Full-order H2 controller (Ac, L, K): xc' = Ac xc + L ym, uf = K xc."""
    Ag, Bu, Bd, Cm, Dm, Cz, Dz = generalized_plant(p, w)
    n = Ag.shape[0]
    R = np.array([[w.r]]) + Dz.T @ Dz
    P = solve_continuous_are(Ag, Bu, Cz.T @ Cz + 1e-12 * np.eye(n), R, s=Cz.T @ Dz)
    K = -np.linalg.solve(R, Bu.T @ P + (Cz.T @ Dz).T)
    V = np.diag([w.r_a, w.r_d])
    Sg = solve_continuous_are(Ag.T, Cm.T, Bd @ Bd.T, V)
    L = Sg @ Cm.T @ np.linalg.inv(V)
    return Ag + Bu @ K - L @ Cm - L @ Dm @ K, L, K


def _psd_sqrt(M: np.ndarray) -> np.ndarray:
    ev, V = np.linalg.eigh((M + M.T) / 2)
    return V @ np.diag(np.sqrt(np.clip(ev, 1e-30, None)))


def balanced_truncation(Ac: np.ndarray, Bc: np.ndarray, Cc: np.ndarray, order: int) -> Mats:
    """Square-root balanced truncation (Ac stable); returns (Ar, Br, Cr, Hankel s.v.)."""
    if np.linalg.eigvals(Ac).real.max() >= 0:
        raise InputError("the H2 controller is unstable: raise r_a (less observer gain)")
    Lc = _psd_sqrt(solve_continuous_lyapunov(Ac, -Bc @ Bc.T))
    Lo = _psd_sqrt(solve_continuous_lyapunov(Ac.T, -Cc.T @ Cc))
    U, s, Vt = svd(Lo.T @ Lc)
    S1 = np.diag(s[:order] ** -0.5)
    Tl, Tr = S1 @ U[:, :order].T @ Lo.T, Lc @ Vt[:order].T @ S1
    return Tl @ Ac @ Tr, Tl @ Bc, Cc @ Tr, s


def h2_cost_reduced(
    Ar: np.ndarray, Br: np.ndarray, Cr: np.ndarray, w: H2Weights, G: Mats, noise: float
) -> float:
    """Design-model LQG cost E[z'z + r uf^2] of a reduced controller (inf if unstable)."""
    Ag, Bu, Bd, Cm, Dm, Cz, Dz = G
    n, nc = Ag.shape[0], Ar.shape[0]
    Acl = np.block([[Ag, Bu @ Cr], [Br @ Cm, Ar + Br @ Dm @ Cr]])
    if np.linalg.eigvals(Acl).real.max() >= -1e-3:
        return math.inf
    Bn = np.vstack([np.hstack([Bd, np.zeros((n, 2))]), np.hstack([np.zeros((nc, 1)), Br])])
    P = solve_continuous_lyapunov(Acl, -Bn @ np.diag([1.0, noise * w.r_a, noise * w.r_d]) @ Bn.T)
    Cc = np.vstack([np.hstack([Cz, Dz @ Cr]), np.hstack([np.zeros((1, n)), math.sqrt(w.r) * Cr])])
    return float(np.trace(Cc @ P @ Cc.T))


def refine_reduced(
    Ar: np.ndarray, Br: np.ndarray, Cr: np.ndarray, p: QuarterCar, w: H2Weights
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """All (Ar, Br, Cr) entries re-optimized for the design-model H2 cost (Nelder-Mead)."""
    G = generalized_plant(p, w)
    nc = Ar.shape[0]
    s = np.concatenate(
        [
            np.full(nc * nc, max(np.abs(Ar).max(), 1.0)),
            np.abs(Br).ravel() + 1e-3 * np.abs(Br).max(),
            np.abs(Cr).ravel() + 1e-3 * np.abs(Cr).max(),
        ]
    )
    x0 = np.concatenate([Ar.ravel(), Br.ravel(), Cr.ravel()]) / s
    J0 = h2_cost_reduced(Ar, Br, Cr, w, G, w.refine_noise)

    def unpack(x: np.ndarray) -> Mats:
        y = x * s
        return (
            y[: nc * nc].reshape(nc, nc),
            y[nc * nc : nc * nc + 2 * nc].reshape(nc, 2),
            y[nc * nc + 2 * nc :].reshape(1, nc),
        )

    def f(x: np.ndarray) -> float:
        A_, B_, C_ = unpack(x)
        J = h2_cost_reduced(A_, B_, C_, w, G, w.refine_noise)
        return J / J0 if math.isfinite(J) else 1e6

    opts = {"maxfev": 4000, "xatol": 1e-5, "fatol": 1e-7, "adaptive": True}
    res = minimize(f, x0, method="Nelder-Mead", options=opts)
    A2, B2, C2 = unpack(res.x)
    return A2, B2, C2, {"J_bt": J0, "J_refined": float(res.fun * J0), "nit": int(res.nit)}


def rho_schedule(fit: tuple[float, float] = (0.3, 0.9)) -> tuple[float, float]:
    """(a, b): least-squares rho (a + b rho) = 1 on the fit range."""
    rr = np.linspace(*fit, 61)
    a, b = np.linalg.lstsq(np.stack([rr, rr * rr], 1), np.ones_like(rr), rcond=None)[0]
    return float(a), float(b)


def assemble(
    p: QuarterCar,
    w: H2Weights,
    eps: float,
    Omega: np.ndarray,
    rho_bounds: tuple[float, float],
    network: Network,
    name: str,
) -> Controller:
    """Steps 1-4: weights -> a 2-vertex Controller (no gamma claimed)."""
    Ac, L, K = h2_controller(p, w)
    Ar, Br, Cr, hsv = balanced_truncation(Ac, L, K, w.order)
    extra: dict[str, Any] = {}
    if w.refine:
        Ar, Br, Cr, extra["refine"] = refine_reduced(Ar, Br, Cr, p, w)
    a, b = rho_schedule() if w.rho_nom <= 0 else (1.0 / w.rho_nom, 0.0)
    verts = tuple(
        Vertex(rho=rho, Af=Ar.copy(), Bf=np.zeros_like(Ar), Cf=Br.copy(), Df=Cr * (a + b * rho))
        for rho in (rho_bounds[1], rho_bounds[0])
    )
    return Controller(
        name=name,
        vertices=verts,
        rho_bounds=(float(rho_bounds[0]), float(rho_bounds[1])),
        trigger=Trigger(float(eps), np.asarray(Omega, dtype=float)),
        network=network,
        gamma=None,
        gamma_source="not certified",
        description=(
            "Wk-weighted H2 (LQG) DOFC with a Pade data-age model, balanced truncation to "
            f"{w.order} states{' + H2 refinement' if w.refine else ''}, Bf = 0, Df scheduled "
            f"rho (a + b rho) = 1 (a = {a:.4f}, b = {b:.4f}); can-hil design --objective comfort"
        ),
        plant=p.to_dict(),
        extra={
            "comfort_design": {
                "weights": asdict(w),
                "eps": float(eps),
                "Omega": np.asarray(Omega, float).tolist(),
                "hankel_sv": hsv[:8].tolist(),
                **extra,
            }
        },
    )


def add_slow(c: Controller, sigma: float, k_s: float) -> Controller:
    """Append one slow real controller state: a unit-DC-gain low-pass (pole -sigma, 1/s)
    of the held deflection, fed to the force with k_s N/m scheduled like Df
    (k_s (a + b rho_j)).  The loop then ends the bump on a slow non-oscillating tail, so
    the relative trigger (eq. 16) stops releasing packets (docs/comfort.md)."""
    a, b = rho_schedule()
    vs = []
    for v in c.vertices:
        n = v.Af.shape[0] + 1
        A2 = np.zeros((n, n))
        A2[:-1, :-1], A2[-1, -1] = v.Af, -sigma
        C2 = np.zeros((n, 2))
        C2[:-1], C2[-1, 1] = v.Cf, sigma
        D2 = np.zeros((1, n))
        D2[0, :-1], D2[0, -1] = v.Df[0], k_s * (a + b * v.rho)
        vs.append(replace(v, Af=A2, Bf=np.zeros_like(A2), Cf=C2, Df=D2))
    desc = c.description + f"; + slow tail state (sigma = {sigma:g} 1/s, k_s = {k_s:g} N/m)"
    return replace(c, vertices=tuple(vs), description=desc)


def check_scenarios() -> list[tuple[str, Any, bool]]:
    """(label, scenario, check deflection and tyre load too) of the limit checks."""
    from can_hil.model.road import ISO8608Road
    from can_hil.model.scenario import load

    b = load("bump")  # the paper's fault profile and uniform delays, 10 s
    out: list[tuple[str, Any, bool]] = [
        (f"bump seed {s}", replace(b, seed=s), True) for s in (0, 1)
    ]
    for s in (0, 1):
        road = ISO8608Road(road_class="C", speed_kmh=80.0, seed=s)
        sc = replace(b, name="iso-C-80", seed=s, road=road)
        out.append((f"ISO 8608 C 80 km/h seed {s}", sc, False))
    return out


def _limit_peaks(c: Controller, lim: Limits) -> dict[str, tuple[float, float, str]]:
    """Worst (value, limit, where) of each limit over the check scenarios."""
    from can_hil.sim.simulate import simulate

    worst = {
        "force": (0.0, lim.margin * lim.uf_max, ""),
        "zmax": (0.0, lim.zmax, ""),
        "tyre": (0.0, lim.tyre_max, ""),
    }
    for label, sc, full in check_scenarios():
        res = simulate(sc, c)
        vals = {"force": float(np.abs(res.uf).max())}
        if full:
            vals["zmax"] = float(np.abs(res.deflection).max())
            vals["tyre"] = float(np.abs(res.tyre_load).max())
        for k, v in vals.items():
            if not v <= worst[k][0]:
                worst[k] = (v, worst[k][1], label)
    return worst


LIMIT_NAMES = {"force": "--force-limit (N)", "zmax": "--zmax (m)", "tyre": "--tyre-limit (1)"}


def design(
    plant: QuarterCar | None = None,
    weights: H2Weights | None = None,
    limits: Limits | None = None,
    eps: float = 0.3,
    Omega: np.ndarray | None = None,
    rho_bounds: tuple[float, float] = (0.2, 1.0),
    network: Network | None = None,
    name: str = "comfort",
    progress: Callable[[str], None] | None = None,
) -> tuple[Controller, dict[str, Any]]:
    """Plant + weights + limits + trigger -> (Controller, log).  Raises InputError naming
    the binding limit when r cannot be raised far enough in `limits.max_rounds` rounds."""
    plant = plant or QuarterCar()
    w = weights or H2Weights()
    lim = limits or Limits()
    Om = np.diag([1.0, 3e4]) if Omega is None else np.asarray(Omega, float)
    net = network or Network(0.02, 0.01, 0.05)
    say = progress or (lambda m: None)
    for k, v in (("force limit", lim.uf_max), ("zmax", lim.zmax), ("tyre limit", lim.tyre_max)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{k} must be > 0, got {v}")
    t0 = time.perf_counter()
    rounds: list[dict[str, Any]] = []
    for it in range(1, lim.max_rounds + 1):
        c = assemble(plant, w, eps, Om, rho_bounds, net, name)
        if w.slow_sigma > 0:
            c = add_slow(c, w.slow_sigma, w.slow_k)
        worst = _limit_peaks(c, lim)
        bad = [k for k, (v, lo, _) in worst.items() if not v <= lo]
        rounds.append({"r": w.r, **{f"{k}_peak": v for k, (v, _, _) in worst.items()}})
        say(
            f"round {it}: r = {w.r:.3g} 1/N^2: max |uf| {worst['force'][0]:.0f} N "
            f"(<= {worst['force'][1]:.0f}), max deflection {worst['zmax'][0] * 1e3:.1f} mm "
            f"(< {lim.zmax * 1e3:g}), max tyre load {worst['tyre'][0]:.3f} (< {lim.tyre_max:g})"
            f" [{time.perf_counter() - t0:.1f} s]"
        )
        if not bad:
            break
        w = replace(w, r=w.r * 1.4)
    else:
        k = bad[0]
        v, lo, where = worst[k]
        raise InputError(
            f"infeasible limits: {LIMIT_NAMES[k]} binds: {v:.4g} > {lo:.4g} on {where} after "
            f"{lim.max_rounds} rounds raising the force weight r to {w.r:.3g} 1/N^2"
        )
    log = {"rounds": rounds, "limits": asdict(lim), "design_time_s": time.perf_counter() - t0}
    c.extra["comfort_design"].update(log)
    return c, log
