"""Test helpers around the certificate (`design/certify/certificate.py`): trigger
co-design curves (gamma vs eps, the largest certified eps), unit rescaling (for the
invariance test) and the rho-independent variant of a controller.  The small test
controllers are `can_hil.design.certify.certificate.examples` (the benchmark uses them too).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from can_hil.control.controller import Controller
from can_hil.design.certify.certificate import certify
from can_hil.model.plant import QuarterCar


def rho_independent(ctrl: Controller, vertex: int = 0, name: str | None = None) -> Controller:
    """The controller with vertex `vertex`'s matrices at both vertices (gains independent
    of rho)."""
    v = ctrl.vertices[vertex]
    verts = tuple(replace(v, rho=w.rho) for w in ctrl.vertices)
    return replace(ctrl, name=name or f"{ctrl.name}-vertex{vertex + 1}-only", vertices=verts)


def rescale_units(
    ctrl: Controller, plant: QuarterCar, time_unit: float = 0.1, length_unit: float = 1e-3
) -> tuple[Controller, QuarterCar, dict[str, float], tuple[np.ndarray, float]]:
    """The same physical plant + controller + network written with time in units of
    `time_unit` s and lengths in units of `length_unit` m (mass stays kg).

    Returns (controller', plant', network' {h, tau_m, tau_M}, perf) where perf =
    (Wz, ww) maps the model's z, w back to SI for reporting (certify(..., perf=perf)
    then returns gamma in SI units)."""
    T, Lu = time_unit, length_unit
    # plant parameters: k [kg/s^2] -> k T^2, c [kg/s] -> c T (lengths do not enter)
    p2 = QuarterCar(
        ms=plant.ms,
        mu=plant.mu,
        ks=plant.ks * T**2,
        kt=plant.kt * T**2,
        cs=plant.cs * T,
        ct=plant.ct * T,
    )
    # y = [accel (L/T^2), deflection (L)]: y' = Sy y;  force u' = (T^2 / Lu) u
    Sy = np.diag([T**2 / Lu, 1.0 / Lu])
    fu = T**2 / Lu
    verts = tuple(
        replace(v, Af=T * v.Af, Bf=T * v.Bf, Cf=T * v.Cf @ np.linalg.inv(Sy), Df=fu * v.Df)
        for v in ctrl.vertices
    )
    Si = np.linalg.inv(Sy)
    trig = replace(ctrl.trigger, Omega=Si @ ctrl.trigger.Omega @ Si)
    net = ctrl.network
    net2 = replace(net, h=net.h / T, tau_m=net.tau_m / T, tau_M=net.tau_M / T)
    c2 = replace(
        ctrl,
        name=ctrl.name + "-rescaled",
        vertices=verts,
        trigger=trig,
        network=net2,
        plant=p2.to_dict(),
    )
    perf = (Si, T / Lu)  # z_SI = Sy^-1 z';  w' = (T / Lu) w_SI
    return c2, p2, {"h": net2.h, "tau_m": net2.tau_m, "tau_M": net2.tau_M}, perf


def gamma_vs_eps(ctrl: Controller, eps_values: Sequence[float], **kw: Any) -> list[dict[str, Any]]:
    """Certified gamma for each trigger threshold eps (trigger co-design curve)."""
    out = []
    for e in eps_values:
        r = certify(ctrl, eps=float(e), **kw)
        out.append({"eps": float(e), "certified": r.certified, "gamma": r.gamma, "scope": r.scope})
    return out


def max_eps(
    ctrl: Controller, gamma: float, eps_hi: float = 0.99, tol: float = 0.01, **kw: Any
) -> dict[str, Any]:
    """Largest eps (bisection, absolute tolerance tol) for which certify() gives
    gamma_cert <= gamma.  eps = 0 (time-triggered) is tried first."""
    r0 = certify(ctrl, eps=0.0, **kw)
    if not (r0.certified and r0.gamma is not None and r0.gamma <= gamma):
        return {
            "eps": None,
            "message": "not certified at gamma even time-triggered",
            "gamma0": r0.gamma,
        }
    lo, hi = 0.0, eps_hi
    best = r0
    while hi - lo > tol:
        mid = (lo + hi) / 2
        r = certify(ctrl, eps=mid, **kw)
        if r.certified and r.gamma is not None and r.gamma <= gamma:
            lo, best = mid, r
        else:
            hi = mid
    return {"eps": lo, "gamma": best.gamma, "scope": best.scope}
