"""The LMI data structure of the certificate (`design/certify/certificate.py`) and its
solvers' inputs.

Decision variables live in one vector x; an LMI is M(x) = sym(C0 + sum coef L' V R)
with few matrix variables V.  `lmi_map` gives its svec form (for CLARABEL); the
structured interior-point solver (`design/solver/lmisolve.py`) uses the terms directly.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

#
# Decision variables live in one vector x.  A matrix-valued variable is
# "sym" (k x k symmetric, vech stored), "full" (k x k) or "scalar" (x * M for a
# fixed k x k matrix M: gamma^2 I, Omega = c I).  An LMI is
#   M(x) = sym( C0 + sum_terms coef * L' V R ),   L, R: (k, N)
# and is handed to Clarabel in svec form (upper triangle, column-major,
# off-diagonals * sqrt 2).


@dataclass
class _Var:
    name: str
    kind: str  # sym | full | scalar
    k: int
    off: int
    size: int
    M: np.ndarray | None = None  # fixed matrix of a scalar variable


class _Vars:
    def __init__(self) -> None:
        self.v: dict[str, _Var] = {}
        self.n = 0

    def add(self, name: str, kind: str, k: int, M: np.ndarray | None = None) -> None:
        size = {"sym": k * (k + 1) // 2, "full": k * k, "scalar": 1}[kind]
        self.v[name] = _Var(name, kind, k, self.n, size, M)
        self.n += size

    def value(self, name: str, x: np.ndarray) -> Any:
        var = self.v[name]
        seg = x[var.off : var.off + var.size]
        if var.kind == "scalar":  # x * I (identity of the size its terms need)
            return float(seg[0])
        if var.kind == "full":
            return seg.reshape(var.k, var.k)
        V = np.zeros((var.k, var.k))
        iu = np.triu_indices(var.k)
        V[iu] = seg
        V = V + np.triu(V, 1).T
        return V

    def values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        return {k: self.value(k, x) for k in self.v}


Term = tuple[float, np.ndarray, str, np.ndarray]


@dataclass
class _Lmi:
    """sym(C0 + sum coef L' V R) <= 0 ("neg") or >= 0 ("pos")."""

    name: str
    N: int
    C0: np.ndarray
    terms: list[Term]
    sense: str  # neg | pos
    rho: float | None = None
    eta: float | None = None

    def evaluate(self, vals: dict[str, np.ndarray]) -> np.ndarray:
        M = self.C0.copy()
        for coef, L, name, R in self.terms:
            V = vals[name]
            M = M + (coef * V * (L.T @ R) if np.ndim(V) == 0 else coef * (L.T @ V @ R))
        return (M + M.T) / 2


def _svec_index(N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper triangle, column-major (Clarabel's PSDTriangleConeT), with sqrt-2 weights."""
    il, jl = [], []
    for j in range(N):
        for i in range(j + 1):
            il.append(i)
            jl.append(j)
    ii, jj = np.array(il), np.array(jl)
    w = np.where(ii == jj, 1.0, math.sqrt(2.0))
    return ii, jj, w


_SVEC_CACHE: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _svec_parts(N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if N not in _SVEC_CACHE:
        _SVEC_CACHE[N] = _svec_index(N)
    return _SVEC_CACHE[N]


def svec(M: np.ndarray) -> np.ndarray:
    ii, jj, w = _svec_parts(M.shape[0])
    return w * (M[ii, jj] + M[jj, ii]) / 2


def _lmi_map(lmi_: _Lmi, X: _Vars) -> tuple[sp.csr_matrix, np.ndarray]:
    """svec(M(x)) = F x + f (F sparse, shape (N(N+1)/2, X.n))."""
    ii, jj, w = _svec_parts(lmi_.N)
    f = svec(lmi_.C0)
    blocks: dict[str, np.ndarray] = {}
    for coef, L, name, R in lmi_.terms:
        var = X.v[name]
        if var.kind == "scalar":
            G = coef * (L.T @ R)  # scalar variables are x * I
            col = w * (G[ii, jj] + G[jj, ii]) / 2
            cols = col[:, None]
        else:
            # O[a, b] = outer(L[a], R[b]) restricted to svec entries, symmetrized
            La, Lb = L[:, ii], L[:, jj]  # (k, nsv)
            Ra, Rb = R[:, ii], R[:, jj]
            # entry (i, j) of L' E_ab R = L[a, i] R[b, j]; sym: (L[a,i]R[b,j] + L[a,j]R[b,i]) / 2
            O = (La[:, None, :] * Rb[None, :, :] + Lb[:, None, :] * Ra[None, :, :]) / 2
            O = coef * O * w  # (k, k, nsv)
            k = var.k
            if var.kind == "full":
                cols = O.reshape(k * k, -1).T
            else:
                a, b = np.triu_indices(k)
                cols = (O[a, b] + np.where((a != b)[:, None], O[b, a], 0.0)).T
        blocks[name] = blocks.get(name, 0) + cols
    rows, cidx, vals = [], [], []
    nsv = len(ii)
    for name, cols in blocks.items():
        var = X.v[name]
        r, c = np.nonzero(np.abs(cols) > 1e-15 * np.abs(cols).max())
        rows.append(r)
        cidx.append(c + var.off)
        vals.append(cols[r, c])
    F = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cidx))), shape=(nsv, X.n)
    )
    return F, f


@dataclass
class _Solve:
    status: str
    iterations: int
    time_s: float
    x: np.ndarray | None
    r_prim: float = float("nan")
    r_dual: float = float("nan")


def _clarabel(q: np.ndarray, rows: list[tuple[sp.spmatrix, np.ndarray, Any]], nx: int) -> _Solve:
    """minimize q'x s.t. b - A x in K (rows: (A, b, cone))."""
    import clarabel  # type: ignore[import-untyped]

    A = sp.vstack([r[0] for r in rows]).tocsc()
    b = np.concatenate([r[1] for r in rows])
    cones = [r[2] for r in rows]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_rel = 1e-7
    s.tol_gap_abs = 1e-7
    s.max_iter = 200
    s.max_threads = 1
    try:
        s.direct_solve_method = "qdldl"
    except Exception:  # pragma: no cover
        pass
    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(sp.csc_matrix((nx, nx)), q, A, b, cones, s)
    sol = solver.solve()
    wall = time.perf_counter() - t0
    st = str(sol.status)
    x = np.array(sol.x) if st in ("Solved", "AlmostSolved") else None
    return _Solve(st, int(sol.iterations), wall, x, float(sol.r_prim), float(sol.r_dual))
