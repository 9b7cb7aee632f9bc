"""Host-independent arithmetic for the generated text (mpmath, no BLAS or LAPACK).

The generated tables must be the same text on every machine.  numpy's and
scipy's ``expm``, ``eig`` and matrix products go through BLAS/LAPACK, whose
kernels differ between processors in the last bits; the controller is
strongly non-normal (eigenvector condition ~8e4), so last-bit differences
grow to ~1e-9 relative in the modal basis, enough to flip float32 digits.
So the matrices that are printed are computed here in software arithmetic at
:data:`DPS` significant decimal digits (mpmath, the same result on every
machine), from the float64 values of the controller file taken as exact:

* the discretization ``K_j = [Ad_j Bd_j Cd_j]`` = the first nc rows of
  ``expm(M_j dt)`` (as :func:`can_hil.control.dofc.discretize`);
* the real modal basis of vertex 0's ``Ad`` (canonical as in ``realize``);
* the realization ``dK_j``, ``Dz_j`` in that basis.

Each is then rounded once to float64.  At 50 digits the working error is
~1e-45 relative, so that rounding (and the later one to float32) is of the
mathematically defined value: it changes only if that value lies within
~1e-45 of a rounding boundary.  Entries below :data:`ZERO_BELOW` times the
largest entry of their block are set to exactly 0: those are the couplings
that are zero in exact arithmetic (``T^-1 Ad_0 T`` is block diagonal), left
at ~1e-50 by the working precision; the smallest genuine entry of the paper
controller is 3.5e-11 of its block's largest.
"""

from __future__ import annotations

from typing import Any

import mpmath
import numpy as np

#: Significant decimal digits of the software arithmetic.
DPS = 50
#: Entries below this fraction of their block's largest |entry| are exactly 0.
ZERO_BELOW = 1e-12


def context(dps: int | None = None) -> Any:
    """A private mpmath context at `dps` digits (default DPS; mpmath.mp is left alone)."""
    ctx = mpmath.MPContext()
    ctx.dps = DPS if dps is None else dps
    return ctx


def to_mp(ctx: Any, a: np.ndarray) -> Any:
    """The float64 matrix `a` as an mpmath matrix (every entry exact)."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    return ctx.matrix([[ctx.mpf(float(x)) for x in row] for row in a])


def to_float(m: Any) -> np.ndarray:
    """mpmath matrix -> float64 array, each entry rounded once (real parts only)."""
    return np.array([[float(m[i, j]) for j in range(m.cols)] for i in range(m.rows)])


def zero_small(a: np.ndarray, rel: float = ZERO_BELOW) -> np.ndarray:
    """`a` with entries below rel * max|a| set to exactly 0."""
    a = np.array(a, dtype=float)
    big = float(np.max(np.abs(a))) if a.size else 0.0
    a[np.abs(a) < rel * big] = 0.0
    return a


def discretize(ctx: Any, Af: np.ndarray, Bf: np.ndarray, Cf: np.ndarray, dt: float) -> Any:
    """[Ad Bd Cd] = first nc rows of expm(M dt), M = [[Af Bf Cf]; 0] (mpmath matrix)."""
    nc, ny = Af.shape[0], Cf.shape[1]
    m = 2 * nc + ny
    M = np.zeros((m, m))
    M[:nc, :nc] = Af
    M[:nc, nc : 2 * nc] = Bf
    M[:nc, 2 * nc :] = Cf
    E = ctx.expm(to_mp(ctx, M) * ctx.mpf(dt))
    return E[:nc, :]


def modal_basis(ctx: Any, A: Any) -> Any | None:
    """Real modal basis of A (mpmath matrix), canonical, or None if ill-posed.

    Modes sorted by decreasing |lambda| (positive imaginary part first), each
    eigenvector's largest component made real positive, each real block
    ([Re v, Im v] for a complex pair, v for a real mode) scaled to unit
    Frobenius norm.
    """
    lam, V = ctx.eig(A)
    n = len(lam)
    scale = max(ctx.mpf(1), max(abs(x) for x in lam))
    tiny = ctx.mpf(10) ** (-(ctx.dps // 2)) * scale
    real = [i for i in range(n) if abs(ctx.im(lam[i])) <= tiny]
    upper = [i for i in range(n) if ctx.im(lam[i]) > tiny]
    lower = [i for i in range(n) if ctx.im(lam[i]) < -tiny]
    if len(upper) != len(lower):
        return None
    # one representative per mode (a real eigenvalue, or the pair's upper member): a
    # conjugate pair's two moduli agree only to the working precision, so never sort on both
    used = [False] * n
    cols: list[list[Any]] = []
    for i in sorted(real + upper, key=lambda i: (-abs(lam[i]), -ctx.im(lam[i]), ctx.re(lam[i]))):
        v = [V[r, i] for r in range(n)]
        p = max(range(n), key=lambda r: abs(v[r]))
        c = ctx.conj(v[p])
        v = [x * c for x in v]
        if i in real:
            blk = [[ctx.re(x) for x in v]]
        else:
            rest = [k for k in lower if not used[k]]
            if not rest:
                return None
            j = min(rest, key=lambda k: abs(lam[k] - ctx.conj(lam[i])))
            if abs(lam[j] - ctx.conj(lam[i])) > tiny:
                return None
            used[j] = True
            blk = [[ctx.re(x) for x in v], [ctx.im(x) for x in v]]
        nrm = ctx.sqrt(ctx.fsum(x * x for col in blk for x in col))
        if not nrm > 0:
            return None
        cols.extend([x / nrm for x in col] for col in blk)
    return ctx.matrix([[cols[j][r] for j in range(n)] for r in range(n)])
