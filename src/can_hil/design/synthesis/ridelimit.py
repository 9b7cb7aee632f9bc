"""Delay-limited comfort optimum on ISO 8608 roads: the physical limit beside the a_w rows.

Ideal information pattern: at time t the controller knows the whole plant state and
the road up to t - theta (theta = h + tau_M = 70 ms, the worst age of the data), and
predicts perfectly from there (no sampling, trigger or quantization losses).  With the
Wk filter appended to the plant, X = [x; xw], road rate w white:
  X(t) = Xhat(t | t - theta) + e(t),  e(t) = int_{t-theta}^t e^{AX(t-s)} B1X w(s) ds,
e is independent of everything the controller knows, so the optimal uf = K Xhat with K
the full-state LQR gain of  E[aw^2 + q_d defl^2 + q_t tyre^2 + r uf^2]  (separation),
and the variances are
  E[aw^2] = Cw (Sigma_theta + Xhat_cov) Cw',
  Sigma_theta = int_0^theta e^{AX s} B1X B1X' e^{AX' s} ds,
  Xhat_cov solves (AX+BX K) S + S (AX+BX K)' + e^{AX theta} B1X B1X' e^{AX' theta} = 0.
Passive: Cw Sigma_inf Cw'.  The ratio is independent of the road intensity (white w;
the ISO 8608 n^-2 displacement PSD gives a white road rate over the band).
The force limit |uf| <= 3000 N is then enforced by raising r until a time-domain run of
the same ideal-prediction law on the actual road (seeded) peaks below 3000 N (verified
with saturation as well).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import expm, solve_continuous_are, solve_continuous_lyapunov

from can_hil.model.plant import QuarterCar, normalized_tyre_load, state_space
from can_hil.sim import wk


def augmented(p: QuarterCar | None = None) -> tuple[np.ndarray, ...]:
    """Plant + band-limited Wk: (AX, BX, B1X, CwX, DwX), a_w = CwX X."""
    p = p or QuarterCar()
    A, B, B1, C1, D1 = state_space(p)
    Aw, Bw, Cw, Dw = wk.wk_ss()
    nw = Aw.shape[0]
    AX = np.block([[A, np.zeros((4, nw))], [Bw @ C1[0:1], Aw]])
    BX = np.vstack([B, Bw * D1[0, 0]])
    B1X = np.vstack([B1, np.zeros((nw, 1))])
    CwX = np.hstack([Dw * C1[0:1], Cw])  # Dw = 0
    DwX = Dw * D1[0, 0]
    return AX, BX, B1X, CwX, DwX


def gain(q_d: float, q_t: float, r: float, p: QuarterCar | None = None) -> np.ndarray:
    """Full-state LQR gain (1, 12) of E[a_w^2 + q_d defl^2 + q_t tyre^2 + r uf^2] (SI)."""
    AX, BX, B1X, Cz, Dz = augmented(p)
    Q = Cz.T @ Cz
    Q[0, 0] += q_d
    Q[1, 1] += q_t
    R = np.array([[r + Dz.item() ** 2]])
    S = Cz.T @ Dz
    P = solve_continuous_are(AX, BX, Q, R, s=S)
    return -np.linalg.solve(R, BX.T @ P + S.T)


def variances(
    K: np.ndarray, theta: float, p: QuarterCar | None = None
) -> tuple[float, float, float]:
    """(a_w / passive - 1, passive a_w^2 per unit road-rate intensity, uf variance)."""
    AX, BX, B1X, Cz, Dz = augmented(p)
    Sig_inf = solve_continuous_lyapunov(AX, -B1X @ B1X.T)
    Sig_th = Sig_inf - expm(AX * theta) @ Sig_inf @ expm(AX.T * theta)
    G = expm(AX * theta) @ B1X
    Acl = AX + BX @ K
    Shat = solve_continuous_lyapunov(Acl, -G @ G.T)
    Czc = Cz + Dz @ K
    aw_pass = (Cz @ Sig_inf @ Cz.T).item()
    aw = (Cz @ Sig_th @ Cz.T + Czc @ Shat @ Czc.T).item()
    uf = (K @ Shat @ K.T).item()
    return np.sqrt(aw / aw_pass) - 1, aw_pass, uf


def time_domain(
    K: np.ndarray, theta: float, sc: Any, sat: float = 3000.0, p: QuarterCar | None = None
) -> dict[str, float]:
    """Ideal-prediction law on the actual road: uf = sat(K (X - e)), 1 ms grid."""
    p = p or QuarterCar()
    AX, BX, B1X, Cz, Dz = augmented(p)
    dt = sc.step_s
    n = AX.shape[0]
    t, rho, w = sc.exogenous(dt)
    N = rho.size
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n], M[:n, n + 1] = AX, BX[:, 0], B1X[:, 0]
    Ed = expm(M * dt)
    Phi, Gu, Gw = Ed[:n, :n], Ed[:n, n], Ed[:n, n + 1]
    d = round(theta / dt)
    Phid = np.linalg.matrix_power(Phi, d)
    # e[k] = sum_{j=k-d}^{k-1} Phi^{k-1-j} Gw w[j] (road rate held over each step)
    X, e, wm = np.zeros(n), np.zeros(n), 0.5 * (w[:-1] + w[1:])
    acc, uf_all, defl, tyre = np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)
    C1, D1 = state_space(p)[3:5]
    for k in range(N):
        uf = (K @ (X - e)).item()
        uf = max(-sat, min(sat, uf))
        acc[k] = C1[0] @ X[:4] + D1[0, 0] * uf
        uf_all[k], defl[k] = uf, X[0]
        tyre[k] = normalized_tyre_load(X[:4], p)
        X = Phi @ X + Gu * uf + Gw * wm[k]
        e = Phi @ e + Gw * wm[k] - (Phid @ Gw * wm[k - d] if k >= d else 0.0)
    return dict(
        aw=wk.aw_rms(acc, dt),
        rms=float(np.sqrt(np.mean(acc**2))),
        max_uf=float(np.abs(uf_all).max()),
        max_defl=float(np.abs(defl).max()),
        max_tyre=float(np.abs(tyre).max()),
    )


def passive_td(sc: Any, p: QuarterCar | None = None) -> dict[str, float]:
    return time_domain(np.zeros((1, augmented(p)[0].shape[0])), 0.07, sc, p=p)
