"""A small structured primal-dual interior-point solver for LMI problems.

Why: Clarabel forms a dense (N(N+1)/2)^2 scaling block per PSD cone; for the
59 x 59 Wirtinger LMIs that is ~3 s per iteration for 4 cones (measured), so
a 9-point grid (18 LMIs) would take minutes.  Here every LMI block is

    F_b(x) = C0_b + sum_tau c_tau sym(L_tau' V_tau(x) R_tau)  >= 0

with few matrix variables V (symmetric, full, or scalar * fixed matrix), and
the Schur complement matrix of the HKM direction,
    M_ij = sum_b tr(A_i X_b A_j S_b^{-1}),
is assembled from small products (R X L', L S^{-1} R', ...) pair of terms by
pair of terms, batched over blocks with the same term structure, instead of
from the N^2 x m constraint matrix.  Cost per iteration ~ sum over term pairs
of k1^2 k2^2 (k = variable size) instead of m^2 N^2.

Problem solved (dual form):  minimize q'x  s.t. F_b(x) >= 0 for all b.
Mehrotra predictor-corrector, HKM direction, infeasible start (SDPT3-like).
The result is always re-checked by the caller with numpy eigenvalues.
"""

# ruff: noqa: B023  (the inner closures run inside the iteration that defines them)
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg as sla


@dataclass
class IpmResult:
    x: np.ndarray
    status: str  # Solved | AlmostSolved | MaxIter | Stalled | NumericalError
    iterations: int
    time_s: float
    pobj: float
    dobj: float
    rel_gap: float
    pinf: float
    dinf: float


def _basis_map(var: Any) -> np.ndarray:
    """P (size x k^2): entry j of the variable's parameter vector -> basis matrix
    (row-major vec)."""
    k = var.k
    if var.kind == "full":
        return np.eye(k * k)
    if var.kind == "scalar":
        return var.M.reshape(1, k * k).astype(float)
    a, b = np.triu_indices(k)
    P = np.zeros((len(a), k * k))
    P[np.arange(len(a)), a * k + b] = 1.0
    off = a != b
    P[np.arange(len(a))[off], (b * k + a)[off]] = 1.0
    return P


class _Group:
    """Blocks with identical term structure (same variables, shapes).

    Matrix-variable terms keep their (L, R); all terms of a scalar variable
    (x * I) are summed into one dense matrix D_v = sum c sym(L' R) per block."""

    def __init__(self, blocks: list[Any], X: Any) -> None:
        self.blocks = blocks
        b0 = blocks[0]
        self.N = b0.N
        self.nb = len(blocks)
        C0 = np.array([b.C0 for b in blocks])  # (nb, N, N)
        self.C0 = (C0 + C0.transpose(0, 2, 1)) / 2
        self.terms = []
        self.D: dict[str, np.ndarray] = {}
        for i, (_, _, name, _) in enumerate(b0.terms):
            Ls = np.array([b.terms[i][1] for b in blocks])
            Rs = np.array([b.terms[i][3] for b in blocks])
            cs = np.array([b.terms[i][0] for b in blocks], dtype=float)
            if X.v[name].kind == "scalar":
                D = cs[:, None, None] * (Ls.transpose(0, 2, 1) @ Rs)
                D = (D + D.transpose(0, 2, 1)) / 2
                self.D[name] = self.D.get(name, 0) + D
            else:
                self.terms.append((cs, Ls, name, Rs))

    def lop(self, x: np.ndarray, X: Any) -> np.ndarray:
        """sum c sym(L' V R) per block (nb, N, N) (without C0)."""
        out = np.zeros((self.nb, self.N, self.N))
        for cs, Ls, name, Rs in self.terms:
            out += cs[:, None, None] * (Ls.transpose(0, 2, 1) @ X.value(name, x) @ Rs)
        out = (out + out.transpose(0, 2, 1)) / 2
        for name, D in self.D.items():
            out += x[X.v[name].off] * D
        return out

    def lopT(self, Y: np.ndarray, acc: dict[str, np.ndarray]) -> None:
        """acc[var] += raw gradient: k x k  (c L Y R') for matrix variables, <D, Y> for scalars."""
        for cs, Ls, name, Rs in self.terms:
            G = np.einsum("n,nij->ij", cs, Ls @ Y @ Rs.transpose(0, 2, 1))
            acc[name] = acc.get(name, 0) + G
        for name, D in self.D.items():
            acc[name] = acc.get(name, 0) + np.array([[np.einsum("nij,nij->", D, Y)]])

    def schur(self, X: np.ndarray, Z: np.ndarray, acc: dict[tuple[str, str], np.ndarray]) -> None:
        """acc[(v1, v2)] += raw blocks (d1, d2), d = k^2 (matrix var) or 1 (scalar)."""

        def add(key, G):
            acc[key] = acc.get(key, 0) + G

        pre = [
            (cs, Ls, Rs, name, Ls @ X, Rs @ X, Ls @ Z, Rs @ Z) for cs, Ls, name, Rs in self.terms
        ]
        T = len(pre)
        for i in range(T):
            c1, L1, R1, v1, LX1, RX1, _, _ = pre[i]
            L1t, R1t = L1.transpose(0, 2, 1), R1.transpose(0, 2, 1)
            for j in range(i, T):
                c2, L2, R2, v2, _, _, LZ2, RZ2 = pre[j]
                L2t, R2t = L2.transpose(0, 2, 1), R2.transpose(0, 2, 1)
                cc = c1 * c2 / 4
                k1, k2 = L1.shape[1], L2.shape[1]
                nb = cc.shape[0]

                def op(K, H):  # sum_n cc_n K[n,p,q] H[n,r,s] -> (p, q, r, s)  (one gemm)
                    Km = (cc[:, None] * K.reshape(nb, -1)).T
                    return (Km @ H.reshape(nb, -1)).reshape(
                        K.shape[1], K.shape[2], H.shape[1], H.shape[2]
                    )

                # G[a,b,c,d]: K1[b,c] H1[d,a] + K2[b,d] H2[c,a] + K3[a,c] H3[d,b] + K4[a,d] H4[c,b]
                G = op(RX1 @ L2t, RZ2 @ L1t).transpose(3, 0, 1, 2)  # (b,c,d,a) -> (a,b,c,d)
                G += op(RX1 @ R2t, LZ2 @ L1t).transpose(3, 0, 2, 1)  # (b,d,c,a)
                G += op(LX1 @ L2t, RZ2 @ R1t).transpose(0, 3, 1, 2)  # (a,c,d,b)
                G += op(LX1 @ R2t, LZ2 @ R1t).transpose(0, 3, 2, 1)  # (a,d,c,b)
                G = G.reshape(k1 * k1, k2 * k2)
                add((v1, v2), G)
                if i != j:
                    add((v2, v1), G.T)
        # scalar variables
        DX = {name: D @ X for name, D in self.D.items()}  # D X
        for name in self.D:
            ZDX = Z @ DX[name]  # Z D X
            for cs, Ls, Rs, v2, *_ in pre:
                # G[c,d] = c2/2 [ (R2 Z D X L2')[d,c] + (L2 Z D X R2')[c,d] ]
                A1 = Rs @ ZDX @ Ls.transpose(0, 2, 1)
                A2 = Ls @ ZDX @ Rs.transpose(0, 2, 1)
                G = np.einsum("n,ndc->cd", cs / 2, A1) + np.einsum("n,ncd->cd", cs / 2, A2)
                G = G.reshape(1, -1)
                add((name, v2), G)
                add((v2, name), G.T)
            for name2, D2 in self.D.items():
                # tr(D1 X D2 Z)
                val = float(np.einsum("nij,nji->", DX[name], D2 @ Z))
                add((name, name2), np.array([[val]]))


def _signature(b: Any) -> tuple:
    return (b.N,) + tuple((name, L.shape, R.shape) for _, L, name, R in b.terms)


def _inner(A: list[np.ndarray], B: list[np.ndarray]) -> float:
    return float(sum(np.einsum("nij,nij->", a, b) for a, b in zip(A, B, strict=True)))


def _fnorm(A: list[np.ndarray]) -> float:
    return math.sqrt(sum(float(np.sum(a * a)) for a in A))


def _maxstep(Xs: list[np.ndarray], dXs: list[np.ndarray]) -> float:
    """The largest step a with every X + a dX still positive definite (inf: any)."""
    a = np.inf
    for Xb, dXb in zip(Xs, dXs, strict=True):
        Lc = np.linalg.cholesky(Xb)
        Li = np.linalg.inv(Lc)
        W = Li @ dXb @ Li.transpose(0, 2, 1)
        lam = np.linalg.eigvalsh((W + W.transpose(0, 2, 1)) / 2).min()
        if lam < 0:
            a = min(a, -1.0 / lam)
    return a


class _Ipm:
    """The problem of one solve_lmis() call in its solver's terms: the blocks grouped by
    structure, the maps of the variables and the operators Lop, Lop' and the Schur
    complement."""

    def __init__(self, X: Any, blocks: list[Any], q: np.ndarray) -> None:
        import scipy.sparse as sps

        groups: dict[tuple, list[Any]] = {}
        for b in blocks:
            groups.setdefault(_signature(b), []).append(b)
        self.X, self.q = X, q
        self.G = G = [_Group(bs, X) for bs in groups.values()]
        self.m = X.n
        self.maps = {
            name: sps.csr_matrix(np.eye(1) if v.kind == "scalar" else _basis_map(v))
            for name, v in X.v.items()
        }
        used = {name for g in G for _, _, name, _ in g.terms} | {name for g in G for name in g.D}
        free = [name for name in X.v if name not in used]
        if free:
            raise ValueError(f"variables not used by any block: {free}")
        self.C0 = [g.C0 for g in G]
        self.ntot = sum(g.N * g.nb for g in G)

    def to_vec(self, acc: dict[str, np.ndarray]) -> np.ndarray:
        out = np.zeros(self.m)
        for name, Gk in acc.items():
            v = self.X.v[name]
            out[v.off : v.off + v.size] += self.maps[name] @ np.asarray(Gk).reshape(-1)
        return out

    def lopT(self, Ys: list[np.ndarray]) -> np.ndarray:
        acc: dict[str, np.ndarray] = {}
        for g, Y in zip(self.G, Ys, strict=True):
            g.lopT((Y + Y.transpose(0, 2, 1)) / 2, acc)
        return self.to_vec(acc)

    def lop(self, x: np.ndarray) -> list[np.ndarray]:
        return [g.lop(x, self.X) for g in self.G]

    def start(self) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
        """SDPT3-like starting point (X, S, y)."""
        G, b = self.G, -self.q
        nrmb = float(np.linalg.norm(b))
        Ns = [g.N for g in G]
        nA = 1.0
        for g in G:
            for cs, Ls, _, Rs in g.terms:
                nA = max(
                    nA,
                    float(np.abs(cs).max() * np.linalg.norm(Ls[0], 2) * np.linalg.norm(Rs[0], 2)),
                )
        xi = max(10.0, math.sqrt(max(Ns)), (1 + nrmb) / (1 + nA) * max(Ns))
        nC = max(float(np.abs(g.C0).max()) for g in G)
        eta = max(10.0, math.sqrt(max(Ns)), nA, min(nC, 1e3))
        Xs = [xi * np.broadcast_to(np.eye(g.N), (g.nb, g.N, g.N)).copy() for g in G]
        Ss = [eta * np.broadcast_to(np.eye(g.N), (g.nb, g.N, g.N)).copy() for g in G]
        return Xs, Ss, np.zeros(self.m)

    def schur(self, Xs: list[np.ndarray], Zs: list[np.ndarray]) -> Any:
        """The Cholesky factor of the Schur complement M (HKM); LinAlgError or ValueError
        when M is not positive definite."""
        m, maps = self.m, self.maps
        acc: dict[tuple[str, str], np.ndarray] = {}
        for g, Xb, Zb in zip(self.G, Xs, Zs, strict=True):
            g.schur(Xb, Zb, acc)
        M = np.zeros((m, m))
        for (v1, v2), Gk in acc.items():
            a, bb = self.X.v[v1], self.X.v[v2]
            blk = (maps[v2] @ (maps[v1] @ Gk).T).T
            M[a.off : a.off + a.size, bb.off : bb.off + bb.size] += blk
        M = (M + M.T) / 2
        M += 1e-14 * np.trace(M) / m * np.eye(m)
        return sla.cho_factor(M)

    def direction(
        self,
        cf: Any,
        Xs: list[np.ndarray],
        Zs: list[np.ndarray],
        Rd: list[np.ndarray],
        sig_mu: float,
        corr: tuple | None,
    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """The search direction (dy, dX, dS)."""
        # M dy = -q + sig_mu Lop'(Z) - Lop'(X Rd Z) - Lop'(dXa dSa Z)
        Ys = [sig_mu * Z - Xb @ R @ Z for Z, Xb, R in zip(Zs, Xs, Rd, strict=True)]
        if corr is not None:
            Ys = [
                Yb - dXa @ dSa @ Z for Yb, dXa, dSa, Z in zip(Ys, corr[0], corr[1], Zs, strict=True)
            ]
        rhs = -self.q + self.lopT(Ys)
        dy = sla.cho_solve(cf, rhs)
        Ldy = self.lop(dy)
        dS = [R + ld for R, ld in zip(Rd, Ldy, strict=True)]
        dX = []
        for k, (Z, Xb, dSb) in enumerate(zip(Zs, Xs, dS, strict=True)):
            D = sig_mu * Z - Xb - Xb @ dSb @ Z
            if corr is not None:
                D = D - corr[0][k] @ corr[1][k] @ Z
            dX.append((D + D.transpose(0, 2, 1)) / 2)
        return dy, dX, dS

    def step(
        self,
        cf: Any,
        Xs: list[np.ndarray],
        Ss: list[np.ndarray],
        Zs: list[np.ndarray],
        Rd: list[np.ndarray],
        mu: float,
    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], float, float]:
        """Mehrotra predictor-corrector: (dy, dX, dS, primal step, dual step)."""
        ntot = self.ntot
        # predictor
        dy, dX, dS = self.direction(cf, Xs, Zs, Rd, 0.0, None)
        ap = min(1.0, 0.98 * _maxstep(Xs, dX))
        ad = min(1.0, 0.98 * _maxstep(Ss, dS))
        mu_aff = (
            _inner(
                [Xb + ap * d for Xb, d in zip(Xs, dX, strict=True)],
                [Sb + ad * d for Sb, d in zip(Ss, dS, strict=True)],
            )
            / ntot
        )
        sigma = min(1.0, max(0.0, (mu_aff / mu) ** 3))
        # corrector
        dy, dX, dS = self.direction(cf, Xs, Zs, Rd, sigma * mu, (dX, dS))
        ap = min(1.0, 0.98 * _maxstep(Xs, dX))
        ad = min(1.0, 0.98 * _maxstep(Ss, dS))
        return dy, dX, dS, ap, ad


def solve_lmis(
    X: Any,
    blocks: list[Any],
    q: np.ndarray,
    tol: float = 1e-8,
    max_iter: int = 80,
    verbose: bool = False,
) -> IpmResult:
    """minimize q'x s.t. every block F_b(x) >= 0.  X: certify._Vars; blocks: certify._Lmi-like
    objects with N, C0, terms (sense ignored: every block is ">= 0")."""
    t0 = time.perf_counter()
    P = _Ipm(X, blocks, q)
    C0, b, ntot = P.C0, -q, P.ntot
    nrmC = _fnorm(C0)
    nrmb = float(np.linalg.norm(b))
    Xs, Ss, y = P.start()
    status = "MaxIter"
    it = 0
    best = None
    hist: list[float] = []
    for it in range(1, max_iter + 1):
        Fy = P.lop(y)
        Rd = [c + f - s for c, f, s in zip(C0, Fy, Ss, strict=True)]  # C0 + Lop(y) - S
        Rp = -q + P.lopT(Xs)  # b - A(X), A = -Lop'
        mu = _inner(Xs, Ss) / ntot
        pobj = _inner(C0, Xs)
        dobj = float(b @ y)
        pinf = float(np.linalg.norm(Rp)) / (1 + nrmb)
        dinf = _fnorm(Rd) / (1 + nrmC)
        gap = _inner(Xs, Ss) / (1 + abs(pobj) + abs(dobj))
        if verbose:
            print(
                f"{it:3d} p {pobj: .6e} d {dobj: .6e} gap {gap:.1e} pinf {pinf:.1e} "
                f"dinf {dinf:.1e} mu {mu:.1e}"
            )
        if best is None or max(gap, pinf, dinf) < best[0]:
            best = (max(gap, pinf, dinf), y.copy(), pobj, dobj, gap, pinf, dinf)
        if gap < tol and pinf < tol and dinf < tol:
            status = "Solved"
            break
        hist.append(pinf)
        if it > 25 and min(hist[-12:]) > 0.5 * min(hist[:-12]) and pinf > 1e-4:
            status = "Stalled"  # primal infeasibility no longer decreases: (near) infeasible LMIs
            break
        try:
            Zs = [np.linalg.inv(S) for S in Ss]
            Zs = [(Z + Z.transpose(0, 2, 1)) / 2 for Z in Zs]
            cf = P.schur(Xs, Zs)
        except (np.linalg.LinAlgError, ValueError):
            status = "NumericalError"
            break
        try:
            dy, dX, dS, ap, ad = P.step(cf, Xs, Ss, Zs, Rd, mu)
        except np.linalg.LinAlgError:
            status = "NumericalError"
            break
        if ap < 1e-10 and ad < 1e-10:
            status = "Stalled"
            break
        Xs = [Xb + ap * d for Xb, d in zip(Xs, dX, strict=True)]
        Ss = [Sb + ad * d for Sb, d in zip(Ss, dS, strict=True)]
        y = y + ad * dy
    if status != "Solved" and best is not None:
        if best[0] < 1e-5:
            status = "AlmostSolved"
        y = best[1] if status != "NumericalError" or best[0] < 1e-5 else y
        _, _, pobj, dobj, gap, pinf, dinf = best
    return IpmResult(y, status, it, time.perf_counter() - t0, pobj, dobj, gap, pinf, dinf)
