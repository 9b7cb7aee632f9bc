"""The controller as float32 for the generated C: discretized, in a well-conditioned basis.

Float32 realization.  The published controller is strongly non-normal: its
``Af`` has entries ~1e4 but eigenvalues of modulus 0.2..54 rad/s (eigenvector
condition number ~8e4).  Rounding its discretized ``K = [Ad Bd Cd]`` to float32
in the original coordinates moves the slow poles by up to 70 % of their
imaginary part and changes the force by ~5 % of max|u| on the bump.  The
generator therefore stores the controller in *delta form* in a state basis
``xt = T z`` chosen to make float32 exact enough:

    z[k+1] = z[k] + dK(rho) [z[k]; zd[k]; yt[k]],   u[k] = Dz(rho) z[k],
    dK_j = [T^-1 (Ad_j - I) T,  T^-1 Bd_j T,  T^-1 Cd_j],   Dz_j = Df_j T.

``T`` is either the identity or the real modal basis of vertex 0's ``Ad``
(2x2 rotation blocks for complex pairs); the one whose float32 coefficients
change the controller's y -> u impulse response least is used.  This is an
exact similarity transformation (the ring holds ``z`` at the sampling
instants, ``zd = T^-1 xd``), so ``u`` is the same function of the inputs.
The discretization, ``T``, ``dK`` and ``Dz`` are computed in software
arithmetic (:mod:`can_hil.firmware.exact`), so that the generated tables are
the same on every machine; ``Realization.dd`` holds that discretization.

Refusals (:class:`~can_hil.errors.InputError`):

* the step does not divide h (``control.dofc.discretize``);
* the step is too coarse for the controller's fastest mode:
  ``dt * max_j |eig(Af_j)| <= FASTEST_MODE_LIMIT = 0.5`` is required, i.e. the
  force held over one step lags the fastest controller mode by at most
  ``omega dt / 2 = 0.25 rad`` (14 deg), >= 12.6 steps per period.  The paper
  controller (|eig| = 54.4 rad/s) gives 0.054 at 1 ms and allows steps up to
  9.2 ms (5 ms is the coarsest divisor of h = 20 ms that passes);
* any continuous or discretized matrix entry exceeds ``FLOAT32_MAX_ENTRY =
  1e30`` (float32 overflows at 3.4e38, a state times a gain must fit);
* the float32-rounded realization changes the y -> u impulse response
  (l1 norm, per vertex and measurement channel) by more than
  ``ROUNDING_BOUND = 1e-4`` relative;
* a pole of the discretized controller (``Ad_j`` with the delayed state held,
  ``Ad_j + Bd_j`` with it fed back undelayed, at both vertices and the blend
  midpoint) that is inside the unit circle in float64 leaves it in float32;
* a history ring shorter than ``ceil(tau_M / h) + 2`` samples or not a power
  of two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from can_hil.control.controller import Controller
from can_hil.control.dofc import DiscreteDofc, discretize
from can_hil.control.history import DEFAULT_HISTORY
from can_hil.errors import InputError
from can_hil.firmware import exact

#: dt * max|eig(Af_j)| must not exceed this (see the module docstring).
FASTEST_MODE_LIMIT = 0.5
#: Largest |matrix entry| accepted for float32 storage.
FLOAT32_MAX_ENTRY = 1e30
#: Largest accepted relative change of the y -> u impulse response by float32 rounding.
ROUNDING_BOUND = 1e-4
#: Modal bases worse conditioned than this are not tried (near-defective Ad).
MODAL_COND_MAX = 1e10
#: float32 machine epsilon (2^-23).
EPS32 = float(np.finfo(np.float32).eps)
#: Compiler flags of the shared object built by build_shared (the test adds -pedantic).


@dataclass(frozen=True)
class Realization:
    """A controller discretized at step dt, in the float32-friendly basis xt = T z.

    Shapes: nv vertices, nc controller states, ny measurements, nk = 2 nc + ny.
    """

    dd: DiscreteDofc
    history: int  # samples in the ring (power of two)
    basis: str  # "original" or "modal"
    T: np.ndarray  # (nc, nc), xt = T z
    Tinv: np.ndarray  # (nc, nc)
    dK: np.ndarray  # (nv, nc, nk) float64: [T^-1 (Ad - I) T, T^-1 Bd T, T^-1 Cd]
    Dz: np.ndarray  # (nv, nc) float64: Df T
    rounding_error: float  # relative l1 change of the y -> u impulse response (float32)
    rounding_errors: dict[str, float]  # the same for every basis tried
    fastest_mode: float  # dt * max_j |eig(Af_j)| (dimensionless)
    slow_steps: float  # 1 / (1 - max|eig(Ad_j)|): slowest mode's time constant (steps)
    poles: dict[str, float]  # spectral radii, float64 and float32

    @property
    def controller(self) -> Controller:
        return self.dd.controller

    @property
    def dt(self) -> float:
        return self.dd.dt

    @property
    def nv(self) -> int:
        return self.dK.shape[0]

    @property
    def nc(self) -> int:
        return self.dK.shape[1]

    @property
    def nk(self) -> int:
        return self.dK.shape[2]

    @property
    def ny(self) -> int:
        return self.nk - 2 * self.nc

    @property
    def sps(self) -> int:
        return self.dd.steps_per_sample

    @property
    def dK32(self) -> np.ndarray:
        return self.dK.astype(np.float32)

    @property
    def Dz32(self) -> np.ndarray:
        return self.Dz.astype(np.float32)

    @property
    def high_vertex(self) -> int:
        """Index of the vertex that gets weight a1 = (rho - rho_min) / (rho_max - rho_min)."""
        v = self.controller.vertices
        return 0 if len(v) == 1 or v[0].rho >= v[1].rho else 1


def _modal_basis(ctx: Any, A: Any) -> Any | None:
    """exact.modal_basis of A (mpmath), or None if it fails or is worse conditioned than
    MODAL_COND_MAX (near-defective A)."""
    try:
        T = exact.modal_basis(ctx, A)
    except (ZeroDivisionError, ValueError, ArithmeticError, RuntimeError):
        return None
    if T is None:
        return None
    Tf = exact.to_float(T)
    if not np.all(np.isfinite(Tf)) or np.linalg.cond(Tf) > MODAL_COND_MAX:
        return None
    return T


def _impulse_error(
    A: np.ndarray, B: np.ndarray, D: np.ndarray, Ar: np.ndarray, Br: np.ndarray, Dr: np.ndarray
) -> float:
    """max over input columns of sum|h_r - h| / sum|h|, h[n] = D A^n B, rounded h_r likewise.

    The horizon covers 10 time constants of the slowest mode (at least 640, at
    most 2e5 steps; shorter for growing modes, so the response stays finite).
    """
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if rho < 1.0:
        n = 10.0 / max(1.0 - rho, 1e-12)
    elif rho == 1.0:
        n = 2e5
    else:
        n = math.log(1e6) / math.log(rho)
    m = 64
    chunks = int(min(max(math.ceil(n / m), 10), 2e5 / m))

    def observability(A_: np.ndarray, D_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows, P = [], np.eye(A_.shape[0])
        for _ in range(m):
            rows.append(D_ @ P)
            P = A_ @ P
        return np.array(rows), P  # (m, nc), A^m

    O, Am = observability(A, D)
    Or, Amr = observability(Ar, Dr)
    X, Xr = B.copy(), Br.copy()
    num = np.zeros(B.shape[1])
    den = np.zeros(B.shape[1])
    for _ in range(chunks):
        H, Hr = O @ X, Or @ Xr
        num += np.abs(Hr - H).sum(axis=0)
        den += np.abs(H).sum(axis=0)
        X, Xr = Am @ X, Amr @ Xr
    rel = [float(a / b) for a, b in zip(num, den, strict=True) if b > 0]
    return max(rel, default=0.0)


def _check_entries(ctrl: Controller) -> None:
    for j, v in enumerate(ctrl.vertices):
        for k in ("Af", "Bf", "Cf", "Df"):
            m = float(np.max(np.abs(getattr(v, k))))
            if m > FLOAT32_MAX_ENTRY:
                raise InputError(
                    f"controller {ctrl.name!r}: vertices[{j}].{k} has an entry of magnitude "
                    f"{m:.3g} > {FLOAT32_MAX_ENTRY:.0e}: it would overflow float32 "
                    "(max 3.4e38) once multiplied by a state; rescale the controller"
                )


def _radius(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def realize(
    ctrl: Controller | None,
    dt: float,
    history: int = DEFAULT_HISTORY,
    basis: str = "auto",
) -> Realization:
    """Discretize `ctrl` at step `dt` (s) and pick/validate its float32 realization.

    basis: "auto" (the better of "original" and "modal"), or force one of them.
    Raises InputError with a one-line reason for every refusal listed in the
    module docstring.
    """
    if basis not in ("auto", "original", "modal"):
        raise InputError(f"basis must be auto, original or modal, got {basis!r}")
    if ctrl is None:
        raise InputError("the passive controller has no control law to generate (u = 0)")
    if isinstance(history, bool) or not isinstance(history, int) or history < 1:
        raise InputError(f"history must be a positive integer number of samples, got {history!r}")
    if history & (history - 1) or history > 1 << 16:
        raise InputError(f"history must be a power of two <= 65536 samples, got {history}")
    _check_entries(ctrl)
    dd = discretize(ctrl, dt)
    net = ctrl.network
    need = math.ceil(net.tau_M / net.h - 1e-9) + 2
    if history < need:
        raise InputError(
            f"history of {history} samples is too short for delays up to tau_M = "
            f"{net.tau_M} s at h = {net.h} s: need >= ceil(tau_M/h) + 2 = {need}"
        )
    wmax = max(float(np.max(np.abs(np.linalg.eigvals(v.Af)))) for v in ctrl.vertices)
    fastest = dt * wmax
    if fastest > FASTEST_MODE_LIMIT:
        raise InputError(
            f"step {dt * 1e3:g} ms is too coarse for the controller's fastest mode "
            f"(|eig(Af)| = {wmax:.4g} rad/s): dt * |eig| = {fastest:.3g} > "
            f"{FASTEST_MODE_LIMIT} (rule: the force held over one step may lag the fastest "
            f"mode by at most 0.25 rad); use a step <= {FASTEST_MODE_LIMIT / wmax * 1e3:.3g} ms "
            "that divides h"
        )
    nc = ctrl.nc
    I = np.eye(nc)
    # the printed matrices are computed in software arithmetic (exact.py): the same on
    # every machine, where BLAS/LAPACK kernels differ in the last bits
    ctx = exact.context()
    Kx = [exact.discretize(ctx, v.Af, v.Bf, v.Cf, dd.dt) for v in ctrl.vertices]
    dd = DiscreteDofc(ctrl, dd.dt, np.array([exact.to_float(k) for k in Kx]), dd.Df)
    Ad = dd.K[:, :, :nc]
    Cd = dd.K[:, :, 2 * nc :]
    bases: list[tuple[str, Any]] = []
    if basis in ("auto", "original"):
        bases.append(("original", ctx.eye(nc)))
    Tm = _modal_basis(ctx, Kx[0][:nc, :nc]) if basis in ("auto", "modal") else None
    if Tm is not None:
        bases.append(("modal", Tm))
    elif basis == "modal":
        raise InputError(
            f"controller {ctrl.name!r}: vertex 0's Ad has no well-conditioned real modal basis"
        )
    candidates = []
    errors: dict[str, float] = {}
    Ix = ctx.eye(nc)
    for name, Tx in bases:
        Tix = ctx.inverse(Tx)
        dK = np.array(
            [
                np.hstack(
                    [
                        exact.zero_small(exact.to_float(Tix * (K[:, :nc] - Ix) * Tx)),
                        exact.zero_small(exact.to_float(Tix * K[:, nc : 2 * nc] * Tx)),
                        exact.zero_small(exact.to_float(Tix * K[:, 2 * nc :])),
                    ]
                )
                for K in Kx
            ]
        )
        Dz = np.array(
            [exact.zero_small(exact.to_float(exact.to_mp(ctx, Df) * Tx))[0] for Df in dd.Df]
        )
        T, Ti = exact.to_float(Tx), exact.to_float(Tix)
        big = max(float(np.max(np.abs(dK))), float(np.max(np.abs(Dz))))
        if not math.isfinite(big) or big > FLOAT32_MAX_ENTRY:
            errors[name] = math.inf
            continue
        dK32 = dK.astype(np.float32).astype(float)
        Dz32 = Dz.astype(np.float32).astype(float)
        err = max(
            _impulse_error(
                Ad[j], Cd[j], dd.Df[j], I + dK32[j, :, :nc], dK32[j, :, 2 * nc :], Dz32[j]
            )
            for j in range(dK.shape[0])
        )
        errors[name] = err
        candidates.append((err, name, T, Ti, dK, Dz))
    if not candidates:
        raise InputError(
            f"controller {ctrl.name!r} at step {dt} s: the discretized matrices have entries "
            f"beyond {FLOAT32_MAX_ENTRY:.0e} in every basis tried: float32 would overflow"
        )
    err, name, T, Ti, dK, Dz = min(candidates, key=lambda c: c[0])
    if not err <= ROUNDING_BOUND:
        tried = ", ".join(f"{k} {v:.2e}" for k, v in errors.items())
        raise InputError(
            f"controller {ctrl.name!r} at step {dt} s would lose precision in float32: "
            f"rounding its discretized matrices changes the y -> u impulse response by "
            f"{err:.2e} (relative l1) > bound {ROUNDING_BOUND:.0e} (bases tried: {tried})"
        )
    # poles of the discretized controller, float64 vs float32, vertices and blend midpoint
    dK32 = dK.astype(np.float32)
    poles: dict[str, float] = {}
    mats64 = [dK[j] for j in range(dK.shape[0])]
    mats32 = [dK32[j].astype(float) for j in range(dK.shape[0])]
    if dK.shape[0] == 2:
        mats64.append(0.5 * dK[0] + 0.5 * dK[1])
        mats32.append((np.float32(0.5) * dK32[0] + np.float32(0.5) * dK32[1]).astype(float))
    labels = [f"vertex{j}" for j in range(dK.shape[0])] + (["mid"] if dK.shape[0] == 2 else [])
    for lab, M64, M32 in zip(labels, mats64, mats32, strict=True):
        for what, sel in (("held", False), ("fed", True)):
            A64 = I + M64[:, :nc] + (M64[:, nc : 2 * nc] if sel else 0.0)
            A32 = I + M32[:, :nc] + (M32[:, nc : 2 * nc] if sel else 0.0)
            r64, r32 = _radius(A64), _radius(A32)
            poles[f"{lab}_{what}_f64"] = r64
            poles[f"{lab}_{what}_f32"] = r32
            if r64 < 1.0 <= r32:
                raise InputError(
                    f"controller {ctrl.name!r} at step {dt} s: in float32 a pole of the "
                    f"discretized controller ({lab}, delayed state "
                    f"{'fed back undelayed' if sel else 'held'}) leaves the unit circle: "
                    f"|z| = 1 - {1.0 - r64:.2e} in float64, 1 + {r32 - 1.0:.2e} in float32"
                )
    rad = max(_radius(Ad[j]) for j in range(Ad.shape[0]))
    slow = 1.0 / max(1.0 - rad, 1e-12)
    return Realization(
        dd=dd,
        history=history,
        basis=name,
        T=T,
        Tinv=Ti,
        dK=dK,
        Dz=Dz,
        rounding_error=float(err),
        rounding_errors=errors,
        fastest_mode=fastest,
        slow_steps=slow,
        poles=poles,
    )


def tolerance(real: Realization) -> float:
    """Bound on max|u_C - u_Python| relative to max|u| (dimensionless).

    Two contributions: the float32 coefficients (their measured effect on the
    impulse response, ``rounding_error``, times 2 for the blend) and the float32
    arithmetic.  Per step each state row commits nk + 1 roundings of at most
    eps32/2 relative (the nk products and sums and the delta-form add); the
    errors are uncorrelated from step to step and are forgotten with the
    slowest mode's time constant N = slow_steps, so they add up like a random
    walk of N steps: (nk + 1) * eps32/2 * sqrt(N).  For the paper controller at
    1 ms: nk = 10, N = 5.9e3 steps, so 11 * 6e-8 * 77 = 5.0e-5.
    """
    arith = (real.nk + 1) * (EPS32 / 2.0) * math.sqrt(real.slow_steps)
    return 2.0 * real.rounding_error + arith


def flops_per_step(real: Realization) -> dict[str, int]:
    """Floating-point operations (add, sub, mul) of one non-safe dofc_step, from the code.

    The worst case is every non-safe step (a sampling instant only adds an nc-float
    copy, a safe step costs none).  Two vertices: weights 3 (rho - rho_min, * 1/span,
    1 - a1); per blended entry 2 mul + 1 add; per matrix-vector term 1 mul + 1 add;
    delta-form update 1 add per state.  One vertex: no weights, no blend.
    """
    nc, nk = real.nc, real.nk
    if real.nv == 2:
        d = {
            "weights": 3,
            "blend": 3 * nc + 3 * nc * nk,
            "output_matvec": 2 * nc,
            "state_matvec": 2 * nc * nk,
            "delta_add": nc,
        }
    else:
        d = {
            "weights": 0,
            "blend": 0,
            "output_matvec": 2 * nc,
            "state_matvec": 2 * nc * nk,
            "delta_add": nc,
        }
    d["total"] = sum(d.values())
    d["compares"] = 2 if real.nv == 2 else 0
    return d
