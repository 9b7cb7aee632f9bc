"""The gain schedule of a two-vertex DOFC, when it is one number.

When the vertices share Af, Bf and Cf and their Df are parallel (Df_j = s_j D: the
comfort designs, Df(rho_j) = Cr (a + b rho_j)), the force the actuator applies is
uf = rho Df(rho) xc = g(rho) D xc with the scalar g(rho) = rho s(rho), s(rho) =
sum_j w_j(rho) s_j (eq. 49 weights; D = Df at rho_max, so g(rho_max) = rho_max).  Every
closed-loop matrix is then affine in g, and g, quadratic in rho, maps [rho_min, rho_max]
onto [g_lo, g_hi]: a certificate whose LMIs are convex in the loop matrices, imposed at
the two rho where g is extreme, holds for every rho of the range
(`design.certify.certificate`, `design.certify.sampled_interval`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from can_hil.control.controller import Controller

TOL_SHARED = 1e-12  # relative: vertices "share" a matrix / have parallel Df below this


@dataclass(frozen=True)
class Schedule:
    """uf = g(rho) D xc with g(rho) = rho (alpha + beta rho) on [rho_min, rho_max]."""

    D: np.ndarray  # (nc,) Df at rho_max, N per unit controller state
    alpha: float
    beta: float
    rho_bounds: tuple[float, float]

    def g(self, rho: float) -> float:
        return float(rho * (self.alpha + self.beta * rho))

    def g_range(self) -> tuple[float, float, float, float]:
        """(g_lo, g_hi, rho at g_lo, rho at g_hi) over the fault range."""
        lo, hi = self.rho_bounds
        pts = [lo, hi]
        if self.beta != 0:
            r0 = -self.alpha / (2 * self.beta)
            if lo < r0 < hi:
                pts.append(r0)
        gs = [self.g(r) for r in pts]
        i, j = int(np.argmin(gs)), int(np.argmax(gs))
        return gs[i], gs[j], pts[i], pts[j]


def schedule(ctrl: Controller) -> Schedule | None:
    """The scalar schedule of `ctrl`, or None when its vertices differ in more than the
    length of Df (then the loop depends on rho through more than one number)."""
    vs = ctrl.vertices
    lo, hi = ctrl.rho_bounds
    if len(vs) == 1:
        return Schedule(np.asarray(vs[0].Df, float).ravel(), 1.0, 0.0, (lo, hi))
    if len(vs) != 2:
        return None
    for k in ("Af", "Bf", "Cf"):
        a, b = np.asarray(getattr(vs[0], k), float), np.asarray(getattr(vs[1], k), float)
        if np.abs(a - b).max() > TOL_SHARED * max(np.abs(a).max(), np.abs(b).max(), 1e-300):
            return None
    w = ctrl.weights(hi)
    top = int(np.argmax(w))  # the vertex at rho_max
    D = np.asarray(vs[top].Df, float).ravel()
    other = np.asarray(vs[1 - top].Df, float).ravel()
    c = float(other @ D / max(float(D @ D), 1e-300))
    if np.abs(other - c * D).max() > TOL_SHARED * max(np.abs(other).max(), 1e-300):
        return None
    s = [float(ctrl.weights(r) @ np.array([1.0, c] if top == 0 else [c, 1.0])) for r in (lo, hi)]
    beta = (s[1] - s[0]) / (hi - lo)
    return Schedule(D, s[0] - beta * lo, beta, (lo, hi))


__all__ = ["Schedule", "schedule"]
