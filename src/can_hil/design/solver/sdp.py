"""The semidefinite-programming machinery shared by Theorems 1 and 2.

Dimensions, margins and tolerances, the unit scaling of the plant (`Scaling`:
the LMIs are solved in scaled units and every public number is SI), the solver
call with its status words, and the symmetric block algebra the LMIs are
written in.  Units: gamma is the L2 gain from w = dzr/dt (m/s) to
z = [zs'' (m/s^2), zs - zu (m)], i.e. in (m/s^2 or m) per (m/s).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from can_hil.design import settings
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar, state_space

SOLVERS = ("CLARABEL", "SCS")
NX = 4  # plant states
NC = 4  # controller states (full order, as the paper)
NY = 2  # measured outputs
NZ = 2  # controlled outputs
NW = 1  # disturbance inputs
NU = 1  # actuators (m = 1: two polytope vertices)

LMI_MARGIN = 1e-7  # strictness margin of "< 0" / "> 0" constraints (scaled units)
ANALYSIS_REG = 1e-6  # weight of the trace regularization of the analysis SDP
CHECK_TOL = 1e-6  # relative gamma tolerance of the re-certification (a)
POS_MARGIN_FRACTION = 1e-3  # analysis margin problem: "> 0" constraints get t / 1000
INTERIOR_RHO = (0.2, 0.4, 0.6, 0.8, 1.0)
BACKOFFS = (
    1e-3,
    3e-3,
    1e-2,
    3e-2,
    1e-1,
)  # relative gamma back-offs tried for a verified point  # delay-free stability check points (c)

Progress = Callable[[str], None]
GAMMA_UNIT_TXT = settings.GAMMA_UNIT


class DesignError(InputError):
    """Synthesis or analysis failed: infeasible, inaccurate, or a failed check.

    `status` is the short machine-readable reason ("infeasible",
    "inaccurate", "solver_error", "check_failed"); the message says which
    constraint set failed and what to relax.
    """

    def __init__(self, message: str, status: str = "infeasible", constraint_set: str = "") -> None:
        super().__init__(message)
        self.status = status
        self.constraint_set = constraint_set


# --------------------------------------------------------------------------- scaling


@dataclass(frozen=True)
class Scaling:
    """Diagonal scaling used inside the SDPs (never visible in results).

    x = diag(tx) xbar, u = su ubar, y = diag(sy) ybar; time stays in
    seconds, w and z stay in SI (so gamma needs no conversion).  tx is
    physical: a 1 kN static force deflects the suspension by ~su/ks and
    the tyre by ~su/kt; velocities are these times the natural frequencies
    sqrt(ks/ms), sqrt((ks+kt)/mu).  For Table 1: tx = [6.5e-3 m, 4.3e-3 m,
    0.13 m/s, 0.30 m/s], su = 1000 N, sw = 4.3e-3 m/s (w scaled so that
    the scaled B1 has entries <= 1; the scaled gamma is sw gamma).  y stays
    in SI (sy = 1), where the
    paper's trigger tangent point Omega = eps~ I lives and Omega ~ I.  The
    scaled A has entries 15..75 instead of 1..2875, B 19..42 instead of
    2.4e-3..1.25e-2.
    """

    tx: np.ndarray  # (4,) m, m, m/s, m/s
    su: float  # N
    sy: np.ndarray  # (2,) m/s^2, m
    sw: float = 1.0  # m/s; w = sw wbar, so gamma_scaled = sw gamma_SI

    def plant(self, p: QuarterCar) -> dict[str, np.ndarray]:
        """Scaled (A, B, B1, Cy, Dy, Cz, Dz) with y = z = C1 x + D1 uf (C2 = C1)."""
        A, B, B1, C1, D1 = state_space(p)
        T, Ti = np.diag(self.tx), np.diag(1.0 / self.tx)
        Syi = np.diag(1.0 / self.sy)
        return {
            "A": Ti @ A @ T,
            "B": Ti @ B * self.su,
            "B1": Ti @ B1 * self.sw,
            "Cy": Syi @ C1 @ T,
            "Dy": Syi @ D1 * self.su,
            "Cz": C1 @ T,
            "Dz": D1 * self.su,
        }


def plant_scaling(p: QuarterCar) -> Scaling:
    """Physical scaling of the quarter car (see `Scaling`)."""
    su = 1000.0
    d1, d2 = su / p.ks, su / p.kt
    w1, w2 = math.sqrt(p.ks / p.ms), math.sqrt((p.ks + p.kt) / p.mu)
    tx = np.array([d1, d2, w1 * d1, w2 * d2])
    # y stays in SI: the paper's Lemma-2 tangent point Omega = eps~ I is stated
    # in SI output units, and Omega is then well conditioned (~diag(1, 1))
    sy = np.ones(NY)
    # w (road rate, m/s) enters the tyre deflection with 1/tx[1] ~ 230: scale it
    # so the scaled B1 has entries <= 1 (gamma^2 ~ 5700 becomes ~0.1)
    _, _, B1, _, _ = state_space(p)
    sw = 1.0 / float(np.abs(B1[:, 0] / tx).max())
    return Scaling(tx, su, sy, sw)


# --------------------------------------------------------------------------- solving


@dataclass
class SolveInfo:
    """One SDP solve: solver-reported status, iterations, residuals, time, size."""

    solver: str
    status: str  # cvxpy status: optimal, optimal_inaccurate, infeasible, ...
    solver_status: str  # the solver's own word (Clarabel: Solved, AlmostSolved, ...)
    iterations: int
    primal_residual: float | None  # solver's relative primal residual
    dual_residual: float | None
    solve_time_s: float  # s, solver time (wall time of the solve call)
    n_variables: int  # scalar decision variables
    n_constraints: int  # cvxpy constraints (LMIs and scalar bounds)
    n_cone_rows: int  # rows of the conic form handed to the solver
    lmi_dims: list[int]  # side length of every LMI
    objective: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _lmi_dims(prob: cp.Problem) -> list[int]:
    return [int(c.args[0].shape[0]) for c in prob.constraints if isinstance(c, cp.constraints.PSD)]


def check_solver(solver: str) -> str:
    s = str(solver).upper()
    if s not in SOLVERS:
        raise InputError(f"unknown solver {solver!r}: use one of {', '.join(SOLVERS)}")
    return s


def solve_sdp(prob: cp.Problem, solver: str, verbose: bool = False) -> SolveInfo:
    """Solve through cvxpy's chain so the solver's own statistics stay visible."""
    # CLARABEL: relative gap 1e-6 instead of its default 1e-8.  These SDPs are
    # degenerate at the optimum and stall at gaps of ~5e-7 ("AlmostSolved");
    # gamma is then accurate to ~3e-7 relative, and every result is re-checked
    # with numpy eigenvalues and re-certified anyway.
    opts: dict[str, Any] = {"tol_gap_rel": 1e-6, "tol_gap_abs": 1e-6}
    if solver == "SCS":
        opts = {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iters": 200000}
    data, chain, inv = prob.get_problem_data(solver)
    if getattr(inv[-1], "solver_options", {}) is None:  # cvxpy fills this only inside solve()
        inv[-1].solver_options = opts
    t0 = time.perf_counter()
    try:
        raw = chain.solve_via_data(prob, data, warm_start=False, verbose=verbose, solver_opts=opts)
    except cp.error.SolverError as exc:  # e.g. a numerical failure inside the solver
        wall = time.perf_counter() - t0
        return SolveInfo(
            solver,
            "solver_error",
            str(exc)[:200],
            0,
            None,
            None,
            wall,
            sum(v.size for v in prob.variables()),
            len(prob.constraints),
            int(data["A"].shape[0]),
            _lmi_dims(prob),
        )
    wall = time.perf_counter() - t0
    try:
        with warnings.catch_warnings():  # cvxpy warns on inaccurate solves; we report them
            warnings.simplefilter("ignore", UserWarning)
            prob.unpack_results(raw, chain, inv)
        status = str(prob.status)
    except cp.error.SolverError:  # raised for solver failures; keep the solver's own word
        status = "solver_error"
    if solver == "CLARABEL":
        sstat, iters = str(raw.status), int(raw.iterations)
        rp, rd = float(raw.r_prim), float(raw.r_dual)
    else:
        info = raw["info"]
        sstat, iters = str(info.get("status")), int(info.get("iter", 0))
        rp, rd = float(info.get("res_pri", np.nan)), float(info.get("res_dual", np.nan))
    return SolveInfo(
        solver=solver,
        status=status,
        solver_status=sstat,
        iterations=iters,
        primal_residual=rp,
        dual_residual=rd,
        solve_time_s=wall,
        n_variables=int(sum(v.size for v in prob.variables())),
        n_constraints=len(prob.constraints),
        n_cone_rows=int(data["A"].shape[0]),
        lmi_dims=_lmi_dims(prob),
        objective=None if status == "solver_error" or prob.value is None else float(prob.value),
    )


def status_word(cvx_status: str) -> str:
    """Our status: optimal | inaccurate | infeasible | unbounded | solver_error."""
    if cvx_status == cp.OPTIMAL:
        return "optimal"
    if cvx_status in (cp.OPTIMAL_INACCURATE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED_INACCURATE):
        return "inaccurate"
    if cvx_status == cp.INFEASIBLE:
        return "infeasible"
    if cvx_status == cp.UNBOUNDED:
        return "unbounded"
    return "solver_error"


# --------------------------------------------------------------------------- block algebra


def sym(sizes: Sequence[int], blocks: dict[tuple[int, int], Any], numeric: bool = False) -> Any:
    """Symmetric block matrix from its upper blocks {(i, k): block, i <= k}; others 0."""
    rows = []
    for i, ni in enumerate(sizes):
        row = []
        for k, nk in enumerate(sizes):
            if (i, k) in blocks:
                b = blocks[(i, k)]
            elif (k, i) in blocks:
                b = blocks[(k, i)].T
            else:
                b = np.zeros((ni, nk))
            row.append(b)
        rows.append(row)
    return np.block(rows) if numeric else cp.bmat(rows)


def delay_blocks(Q1: Any, Q2: Any, R1: Any, R2: Any, S: Any, g: Any, iw: int) -> dict:
    """The blocks Theorems 1 and 2 share: the delay terms of the Lyapunov-Krasovskii
    functional on xi = [theta, theta(t-eta), theta(t-tau_m), theta(t-eta_M), ...]
    and -gamma^2 I on the disturbance row iw (docs/lmi.md)."""
    return {
        (0, 2): R1,
        (1, 1): -2 * R2 - S - S.T,
        (1, 2): R2 + S,
        (1, 3): R2 + S.T,
        (2, 2): Q2 - Q1 - R1 - R2,
        (2, 3): -S.T,
        (3, 3): -Q2 - R2,
        (iw, iw): -g * np.eye(NW),
    }


def sym2(M: Any) -> Any:
    """Symmetric part; keeps cvxpy happy and is exact for block-symmetric M."""
    return (M + M.T) / 2


def max_eig(M: np.ndarray) -> float:
    return float(np.linalg.eigvalsh((M + M.T) / 2).max())
