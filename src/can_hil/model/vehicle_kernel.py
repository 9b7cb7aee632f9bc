"""The 7-DOF full-vehicle step as one compiled kernel: actuator, outputs and RK4.

The same equations, in the same order of operations, as model/vehicle.py
(Actuator.apply, derivative, rk4_step), which stay the reference: what this
module changes is the cost, not the physics.  Per step the numpy reference
makes about 60 small-array calls (four derivatives of ~12 ufuncs and a
matmul each, the RK4 sums, the actuator's clip), each costing more in call
overhead than its 4 or 14 numbers cost to compute.  Here the parameters are
packed once at start-up into a (14, 4) array, the scratch of the four RK4
stages is allocated once, and one numba-compiled call (can_hil.jit) does the
step on scalars, most of its cost the call itself.  benchmarks/bench_nodes.py
times both paths in one run: 256 us per step in numpy, 6.4 us compiled (40x;
2-core 2 GHz EPYC at a load average of 13 from other jobs, CPU time).
tests/test_vehicle_kernel.py checks the kernel against the reference to
rounding.

Two entry points, so a rig can publish y before it integrates (the order of
emulator/vehicle_rig.py): observe() applies the actuator and evaluates the
derivative at the step's start (corner accelerations, tyre forces,
deflections), advance() finishes the RK4 step from that first stage.  step()
is both at once (the offline simulator).  All three read and write rows k of
arrays the caller allocated for the whole run, so no call allocates.
"""

from __future__ import annotations

import numpy as np

from can_hil.jit import njit
from can_hil.model.vehicle import NQ, Actuator, Arrays, Vehicle

# rows of the packed parameter array (each row: the four corners FL, FR, RL, RR)
_T0, _T1, _T2, _MU, _KS, _KS3, _BF, _RF, _KST, _CR, _CC, _KT, _CT, _F0 = range(14)


def pack(P: Arrays) -> np.ndarray:
    """The per-corner parameters of `P` as one contiguous (14, 4) float64 array."""
    rows = [P.T[:, 0], P.T[:, 1], P.T[:, 2], P.mu, P.ks, P.ks3, P.bump_free, P.rebound_free,
            P.k_stop, P.c_reb, P.c_comp, P.kt, P.ct, P.F0]  # fmt: skip
    return np.ascontiguousarray(np.array(rows, dtype=float))


@njit
def _derivative(par, inv, lift, s, uf, zr, w, ds, cacc, ft):  # pragma: no cover - compiled
    """model/vehicle.py derivative(): ds (14,), corner accelerations (4,), tyre forces (4,)."""
    q0, q1, q2 = s[0], s[1], s[2]
    v0, v1, v2 = s[7], s[8], s[9]
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for i in range(4):
        t0, t1, t2 = par[_T0, i], par[_T1, i], par[_T2, i]
        d = q0 * t0 + q1 * t1 + q2 * t2 - s[3 + i]
        dd = v0 * t0 + v1 * t1 + v2 * t2 - s[10 + i]
        clipped = min(max(d, -par[_BF, i]), par[_RF, i])
        c = par[_CR, i] if dd > 0 else par[_CC, i]
        fs = d * (par[_KS, i] + par[_KS3, i] * d * d) + par[_KST, i] * (d - clipped) + c * dd
        fb = uf[i] - fs
        f = par[_F0, i] + par[_KT, i] * (zr[i] - s[3 + i]) + par[_CT, i] * (w[i] - s[10 + i])
        if lift and f < 0.0:
            f = 0.0
        ft[i] = f
        ds[10 + i] = (f - par[_F0, i] - fb) / par[_MU, i]
        m0 += fb * t0
        m1 += fb * t1
        m2 += fb * t2
    a0, a1, a2 = inv[0] * m0, inv[1] * m1, inv[2] * m2
    for i in range(7):
        ds[i] = s[7 + i]
    ds[7], ds[8], ds[9] = a0, a1, a2
    for i in range(4):
        cacc[i] = par[_T0, i] * a0 + par[_T1, i] * a1 + par[_T2, i] * a2


@njit
def _observe(par, inv, lift, act, k, S, U, RHO, ZR, W, F, UF, CACC, FT, ACC, DEFL, scr):
    """Step k's actuator (lag state F updated), first RK4 stage (scr[0]) and outputs."""
    beta, decay, lim = act[0], act[1], act[2]
    for i in range(4):
        u = U[k, i]
        fbar = u + (F[i] - u) * beta
        F[i] = u + (F[i] - u) * decay
        UF[k, i] = min(max(RHO[k, i] * fbar, -lim), lim)
    s = S[k]
    _derivative(par, inv, lift, s, UF[k], ZR[2 * k], W[2 * k], scr[0], CACC[k], FT[k])
    for c in range(3):
        ACC[k, c] = scr[0, 7 + c]
    for i in range(4):
        DEFL[k, i] = s[0] * par[_T0, i] + s[1] * par[_T1, i] + s[2] * par[_T2, i] - s[3 + i]


@njit
def _advance(par, inv, lift, dt, k, S, UF, ZR, W, scr, limit):
    """S[k+1] by RK4 from the first stage scr[0]; False if a state is beyond `limit` or
    not finite (the caller's divergence error)."""
    s, uf, k1, k2, k3, k4, x = S[k], UF[k], scr[0], scr[1], scr[2], scr[3], scr[4]
    dummy_a, dummy_f = scr[5, :4], scr[5, 4:8]
    h = 0.5 * dt
    n = s.shape[0]
    for i in range(n):
        x[i] = s[i] + h * k1[i]
    _derivative(par, inv, lift, x, uf, ZR[2 * k + 1], W[2 * k + 1], k2, dummy_a, dummy_f)
    for i in range(n):
        x[i] = s[i] + h * k2[i]
    _derivative(par, inv, lift, x, uf, ZR[2 * k + 1], W[2 * k + 1], k3, dummy_a, dummy_f)
    for i in range(n):
        x[i] = s[i] + dt * k3[i]
    _derivative(par, inv, lift, x, uf, ZR[2 * k + 2], W[2 * k + 2], k4, dummy_a, dummy_f)
    g = dt / 6.0
    ok = True
    out = S[k + 1]
    for i in range(n):
        v = s[i] + g * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
        out[i] = v
        if not abs(v) <= limit:
            ok = False
    return ok


class VehicleKernel:
    """The full vehicle's step for one run: parameters packed, scratch allocated, once.

    p, P: the vehicle and its arrays (model/vehicle.py arrays(p)); dt: step (s).
    The run's arrays are the caller's, rows k: S (n+1, 14) state; U, RHO (n, 4)
    command N and fault; ZR, W (2n+1, 4) road height m and rate m/s on the half-step
    grid; outputs UF, CACC, FT, DEFL (n, 4) applied force N, corner acceleration
    m/s^2, tyre force N, deflection m, and ACC (n, 3) heave, pitch and roll
    accelerations.  The actuator's lag state lives here (Actuator's, from rest).
    """

    def __init__(self, p: Vehicle, P: Arrays, dt: float, limit: float = np.inf) -> None:
        a = Actuator(p, dt)
        self.par = pack(P)
        self.inv = np.ascontiguousarray(P.inv_body, dtype=float)
        self.lift = bool(P.liftoff)
        self.act = np.array([a.beta, a.decay, a.limit], dtype=float)
        self.F = np.array(a.f, dtype=float)
        self.dt = float(dt)
        self.limit = float(limit)
        self.scr = np.zeros((6, 2 * NQ))

    def warm(self) -> None:
        """Load (or compile) the kernels now, on a one-step run of zeros, so a real-time
        loop's first step does not; the lag state stays at rest."""
        f = self.F.copy()
        z4, z3, zs = np.zeros((1, 4)), np.zeros((1, 3)), np.zeros((2, 2 * NQ))
        self.step(0, zs, z4, z4, np.zeros((3, 4)), np.zeros((3, 4)), z4.copy(), z4.copy(),
                  z4.copy(), z3, z4.copy())  # fmt: skip
        self.F[:] = f

    def observe(self, k, S, U, RHO, ZR, W, UF, CACC, FT, ACC, DEFL) -> None:
        """Apply step k's commands U[k] (lag, fault RHO[k], saturation) into UF[k]; the
        outputs at the step's start into CACC[k], FT[k], ACC[k], DEFL[k]."""
        _observe(self.par, self.inv, self.lift, self.act, k, S, U, RHO, ZR, W, self.F, UF,
                 CACC, FT, ACC, DEFL, self.scr)  # fmt: skip

    def advance(self, k: int, S, UF, ZR, W) -> bool:
        """S[k+1] from S[k] by RK4 with UF[k] held; call after observe(k).  False when a
        state left [-limit, limit] or is not finite."""
        return bool(_advance(self.par, self.inv, self.lift, self.dt, k, S, UF, ZR, W,
                             self.scr, self.limit))  # fmt: skip

    def step(self, k, S, U, RHO, ZR, W, UF, CACC, FT, ACC, DEFL) -> bool:
        """observe(k) then advance(k)."""
        _observe(self.par, self.inv, self.lift, self.act, k, S, U, RHO, ZR, W, self.F, UF,
                 CACC, FT, ACC, DEFL, self.scr)  # fmt: skip
        return bool(_advance(self.par, self.inv, self.lift, self.dt, k, S, UF, ZR, W,
                             self.scr, self.limit))  # fmt: skip


__all__ = ["VehicleKernel", "pack"]
