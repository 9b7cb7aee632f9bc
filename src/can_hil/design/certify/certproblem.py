"""The certificate's SDP on a set of loops (`design/certify/certificate.py`): assembly for the
structured interior-point solver (`design/solver/lmisolve.py`) or CLARABEL, the margin
problem, and the numpy re-check of every LMI at the returned values.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from can_hil.design.certify.wirtinger import Loop, _variables, positivity_lmis, theta_lmi
from can_hil.design.solver.lmiform import _clarabel, _Lmi, _lmi_map, _Solve, _Vars, svec

POS_FRACTION = 1e-3  # "> 0" constraints carry t / 1000 in the margin problem
BOUND = 1e6  # bound on every LK matrix in the margin problem (internal units)


class _Problem:
    """Theorem-1 LMIs of one controller on a set of internal loops (common variables)."""

    def __init__(
        self,
        loops: list[Loop],
        tau_m: float,
        eta_M: float,
        eps2: float,
        triggered: bool,
        method: str,
        omega_free: bool,
    ) -> None:
        self.loops, self.tau_m, self.eta_M = loops, tau_m, eta_M
        self.eps2, self.triggered, self.method, self.omega_free = (
            eps2,
            triggered,
            method,
            omega_free,
        )
        self.n = loops[0].A0.shape[0]
        self.etas = [tau_m, eta_M] if method == "wirtinger" else [tau_m]
        self.solver = "CLARABEL"

    def lmis(self, g_fixed: float | None, X: _Vars) -> tuple[list[_Lmi], list[_Lmi]]:
        neg = [
            theta_lmi(
                L, eta, self.tau_m, self.eta_M, self.eps2, self.triggered, self.method, g_fixed
            )
            for L in self.loops
            for eta in self.etas
        ]
        return neg, positivity_lmis(self.method, self.n, self.triggered)

    def _assemble(self, g_fixed: float | None, mode: str, margin: float = 0.0):
        import clarabel  # type: ignore[import-untyped]

        X = _variables(self.method, self.n, self.triggered, self.omega_free, g_fixed is not None)
        neg, pos = self.lmis(g_fixed, X)
        it = X.v["t"].off
        rows = []
        for L in neg:  # -M(x) - t I >= 0  ->  b - A x: A = F + svec(I) e_t', b = -f
            F, f = _lmi_map(L, X)
            F = F.tolil()
            F[:, it] = svec(np.eye(L.N))[:, None]
            rows.append((F.tocsr(), -f, clarabel.PSDTriangleConeT(L.N)))
        for L in pos:
            F, f = _lmi_map(L, X)
            if L.sense == "rcc":  # >= 0, no margin
                rows.append((-F, f, clarabel.PSDTriangleConeT(L.N)))
                continue
            # M(x) - frac t I >= 0
            F = F.tolil()
            F[:, it] = -POS_FRACTION * svec(np.eye(L.N))[:, None] if mode == "margin" else 0.0
            rows.append((-F.tocsr(), f, clarabel.PSDTriangleConeT(L.N)))
            if mode == "margin":  # M(x) <= BOUND I
                F2, f2 = _lmi_map(L, X)
                rows.append((F2, BOUND * svec(np.eye(L.N)) - f2, clarabel.PSDTriangleConeT(L.N)))
        q = np.zeros(X.n)
        et = sp.csr_matrix(([1.0], ([0], [it])), shape=(1, X.n))
        if mode == "margin":
            q[it] = -1.0  # maximize t
            rows.append((et, np.array([1.0]), clarabel.NonnegativeConeT(1)))  # t <= 1
        else:
            # t fixed to the required margin; minimize gamma^2 + small trace regularization
            rows.append((et, np.array([margin]), clarabel.ZeroConeT(1)))
            q[X.v["g"].off] = 1.0
            for k in ("P", "Q1", "Q2", "R1", "R2"):
                var = X.v[k]
                a, b = np.triu_indices(var.k)
                q[var.off + np.nonzero(a == b)[0]] += 1e-7
        return X, neg, pos, q, rows

    def _assemble_ipm(self, g_fixed: float | None, mode: str, margin: float = 0.0):
        """The same SDP as `_assemble`, as ">= 0" blocks for lmisolve."""
        mg = mode == "margin"
        X = _variables(
            self.method, self.n, self.triggered, self.omega_free, g_fixed is not None, mg
        )
        neg, pos = self.lmis(g_fixed, X)
        blocks = []
        one = np.eye(1)
        for L in neg:  # -Theta(x) - t I >= 0   (min mode: t = margin, a constant)
            I = np.eye(L.N)
            T = [(-c, A, v, B) for c, A, v, B in L.terms] + ([(-1.0, I, "t", I)] if mg else [])
            blocks.append(_Lmi(L.name, L.N, -L.C0 - (0.0 if mg else margin) * I, T, "neg"))
        frac = POS_FRACTION if mode == "margin" else 0.0
        for L in pos:
            if L.sense == "rcc":
                blocks.append(L)
                continue
            I = np.eye(L.N)
            T = list(L.terms) + ([(-frac, I, "t", I)] if frac else [])
            blocks.append(_Lmi(L.name, L.N, L.C0, T, "pos"))
            if mode == "margin":  # I - V / BOUND >= 0 (scaled so the data are O(1))
                Tb = [(-c / BOUND, A, v, B) for c, A, v, B in L.terms]
                blocks.append(_Lmi(L.name + "<=B", L.N, I.copy(), Tb, "pos"))
        q = np.zeros(X.n)
        if mode == "margin":
            blocks.append(_Lmi("t<=1", 1, one.copy(), [(-1.0, one, "t", one)], "pos"))
            q[X.v["t"].off] = -1.0
        else:
            q[X.v["g"].off] = 1.0
            for k in ("P", "Q1", "Q2", "R1", "R2"):
                var = X.v[k]
                a, b = np.triu_indices(var.k)
                q[var.off + np.nonzero(a == b)[0]] += 1e-7
        return X, neg, pos, q, blocks

    def _run(self, g_fixed, mode, margin=0.0):
        if self.solver == "IPM":
            from can_hil.design.solver import lmisolve

            X, neg, pos, q, blocks = self._assemble_ipm(g_fixed, mode, margin)
            r = lmisolve.solve_lmis(X, blocks, q)
            ok = r.status in ("Solved", "AlmostSolved")
            s = _Solve(r.status, r.iterations, r.time_s, r.x if ok else None, r.pinf, r.dinf)
            return X, neg, pos, s
        X, neg, pos, q, rows = self._assemble(g_fixed, mode, margin)
        return X, neg, pos, _clarabel(q, rows, X.n)

    def minimize(self, margin: float = 1e-8) -> tuple[float | None, _Solve, dict[str, Any] | None]:
        """min gamma^2 s.t. Theta <= -margin I; returns (gamma^2, solve, check at the point)."""
        X, neg, pos, s = self._run(None, "min", margin)
        if s.x is None:
            return None, s, None
        g = float(X.value("g", s.x))
        vals = X.values(s.x)
        chk = self.check(neg, pos, vals)  # neg LMIs built with a variable gamma: evaluate at g
        return g, s, chk

    def margin(self, g: float) -> dict[str, Any]:
        X, neg, pos, s = self._run(g, "margin")
        out: dict[str, Any] = {"solve": s, "ok": False, "t": None}
        if s.x is None:
            return out
        out.update(self.check(neg, pos, X.values(s.x)))  # sets out["vals"] (RCC-fixed)
        out["t"] = float(s.x[X.v["t"].off])
        return out

    @staticmethod
    def check(neg: list[_Lmi], pos: list[_Lmi], vals: dict[str, np.ndarray]) -> dict[str, Any]:
        """numpy eigenvalues of every LMI at the returned values (independent of the svec map).

        The non-strict RCC condition [[R~, X], [X', R~]] >= 0 is made to hold exactly
        first: if its min eigenvalue is lam < 0 (solver rounding), X is shrunk to
        (1 - delta) X with delta = 2 |lam| / lambda_min(R2) (then the block is
        (1-delta) M + delta diag(R~, R~) > 0); the Theta blocks are evaluated with that X."""
        rccL = [L for L in pos if L.sense == "rcc"][0]
        xname = "X" if "X" in vals else "S"
        lam = float(np.linalg.eigvalsh(rccL.evaluate(vals)).min())
        if lam < 0:
            r2 = float(np.linalg.eigvalsh(vals["R2"]).min())
            if r2 > 0:
                vals = dict(vals)
                vals[xname] = (1 - min(1.0, 2 * -lam / r2)) * vals[xname]
        maxeig = [float(np.linalg.eigvalsh(L.evaluate(vals)).max()) for L in neg]
        mineig = {L.name: float(np.linalg.eigvalsh(L.evaluate(vals)).min()) for L in pos}
        strict = [v for k, v in mineig.items() if not k.startswith("[")]
        rcc = [v for k, v in mineig.items() if k.startswith("[")]
        worst = min(min(-m for m in maxeig), min(strict))
        ok = bool(worst > 0 and min(rcc) >= 0)
        return {"maxeig": maxeig, "mineig": mineig, "worst": float(worst), "ok": ok, "vals": vals}
