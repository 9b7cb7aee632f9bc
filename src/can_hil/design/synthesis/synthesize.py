"""`synthesize`: the retarded H-infinity DOFC and its trigger from Theorem 2.

The first solve uses the paper's tangent points, later solves move them to
the previous solution (a convex-concave procedure), which can only lower
gamma.  Every returned controller is re-certified by Theorem 1 and checked
by our own eigenvalue computations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, NoReturn

import numpy as np

from can_hil.control.controller import (
    Controller,
    Network,
    Trigger,
    Vertex,
    check_trigger,
)
from can_hil.design import settings
from can_hil.design.certify.theorem1 import AnalysisResult, analyze
from can_hil.design.closed_loop import delay_free_eigs
from can_hil.design.solver.sdp import (
    BACKOFFS,
    INTERIOR_RHO,
    NX,
    NY,
    DesignError,
    Progress,
    Scaling,
    SolveInfo,
    check_solver,
    max_eig,
    plant_scaling,
    solve_sdp,
    status_word,
)
from can_hil.design.synthesis.theorem2 import (
    Centers,
    Theorem2,
    diagnose_failure,
    implied_theorem1,
    margin_ok,
    recover,
)
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar


@dataclass
class DesignResult:
    """Outcome of `synthesize` (all numbers SI unless stated).

    gamma: H-infinity level of the final Theorem-2 solve (claimed);
    gamma_certified: Theorem 1 re-certification of the recovered controller
    (check a); gamma_theorem2: verified gamma of round 1, i.e. Theorem 2 with
    the paper's Lemma-2 tangent points (gamma_theorem2_min: the solver's
    minimum there, before back-off); history: minimized gamma per round,
    claimed: verified gamma per round.
    """

    controller: Controller
    gamma: float
    gamma_theorem2: float
    gamma_theorem2_min: float
    gamma_certified: float
    eps: float  # 1 (0 for time-triggered)
    Omega: np.ndarray | None  # (2, 2), SI weights of [m/s^2, m]
    status: str
    iterations: int  # convex-concave rounds (Theorem-2 solves)
    solver_iterations: int  # interior-point iterations summed over the rounds
    primal_residual: float | None  # solver-reported, final round
    dual_residual: float | None
    worst_margin: float  # our check (b): min distance to violation over all constraints
    implied_theorem1_max_eig: list[float]  # check of the congruence derivation, per vertex
    solve_time_s: float  # s, sum of the Theorem-2 solves
    total_time_s: float  # s, including checks and re-certification
    n_variables: int
    n_constraints: int
    lmi_dims: list[int]
    history: list[float]
    claimed: list[float]
    solves: list[SolveInfo]
    analysis: AnalysisResult
    stability: dict[str, float]  # rho -> max real part (1/s) of the delay-free loop
    settings: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "gamma": self.gamma,
            "gamma_theorem2": self.gamma_theorem2,
            "gamma_theorem2_min": self.gamma_theorem2_min,
            "claimed": self.claimed,
            "gamma_certified": self.gamma_certified,
            "eps": self.eps,
            "Omega": None if self.Omega is None else self.Omega.tolist(),
            "iterations": self.iterations,
            "solver_iterations": self.solver_iterations,
            "primal_residual": self.primal_residual,
            "dual_residual": self.dual_residual,
            "worst_margin": self.worst_margin,
            "implied_theorem1_max_eig": self.implied_theorem1_max_eig,
            "solve_time_s": self.solve_time_s,
            "total_time_s": self.total_time_s,
            "n_variables": self.n_variables,
            "n_constraints": self.n_constraints,
            "lmi_dims": self.lmi_dims,
            "history": self.history,
            "solves": [s.to_dict() for s in self.solves],
            "stability_max_real_part": self.stability,
            "settings": self.settings,
            "notes": self.notes,
            "analysis": self.analysis.to_dict(),
        }


def synthesize(
    plant: QuarterCar | None = None,
    rho_bounds: tuple[float, float] = (settings.RHO_MIN, settings.RHO_MAX),
    h: float = settings.H,
    tau_m: float = settings.TAU_MIN,
    tau_M: float = settings.TAU_MAX,
    eps_min: float = settings.EPS_MIN,
    fault_tolerant: bool = True,
    time_triggered: bool = False,
    shared_output: bool = False,
    solver: str = settings.SOLVER,
    verbose: bool = False,
    max_iter: int = settings.MAX_ITER,
    rtol: float = 2e-3,
    name: str | None = None,
    progress: Progress | None = None,
) -> DesignResult:
    """Design the retarded DOFC and trigger weight with Theorem 2 (eqs. 37-38).

    plant: quarter-car parameters (Table 1 by default).
    rho_bounds: (rho_min, rho_max) actuator effectiveness (1); vertices are
        rho_max (vertex 1) and rho_min (vertex 2), eq. 49.
    h, tau_m, tau_M: sampling period and network delay bounds (s).
    eps_min: eps0 of Remark 5: eps >= eps_min (1); ignored if time_triggered.
    fault_tolerant: False = Theorem 2 at the single vertex rho = rho_max
        (the paper's design "without the polytope"); True = both vertices.
    time_triggered: eps = 0, the trigger rows drop out (every sample sent).
    shared_output: (beyond the paper) one Cf and one Df for both vertices,
        only Af, Bf vary with rho.  Then the closed loop of the interpolated
        controller is affine in rho, the two vertex LMIs imply the LMI at
        every rho in the bounds, and the re-certification (a) imposes
        Theorem 1 at the vertices AND the interior points.  With the paper's
        free Cf_j, Df_j the vertex LMIs say nothing about interior rho.
    max_iter, rtol: convex-concave rounds (round 1 = Theorem 2 as printed)
        and the relative gamma improvement below which they stop.
    Each round minimizes gamma, then re-solves at gamma (1 + b), b in
    BACKOFFS, maximizing the margin of all LMIs until our own eigenvalue
    check accepts the point; the controller is recovered from that strictly
    feasible point and gamma (1 + b) is the claimed level.

    Every returned controller passed: (a) Theorem 1 certifies it at the
    claimed gamma; (b) every LMI of the final solve holds at the returned
    values (numpy eigenvalues) and so does the exact Theorem-1 matrix at the
    implied P, Q, R, S; (c) the delay-free loop is stable at rho_min, at the
    INTERIOR_RHO points inside the bounds, and at rho_max; (d) all matrices
    are finite.  Any failure raises DesignError (an InputError).
    """
    t_start = time.perf_counter()
    plant = QuarterCar() if plant is None else plant
    solver, rho_bounds, trig = _check_inputs(
        solver, rho_bounds, h, tau_m, tau_M, eps_min, time_triggered, max_iter
    )
    say = progress or (lambda msg: None)
    lo, hi = rho_bounds
    vertices = [hi, lo] if fault_tolerant else [hi]
    sc = plant_scaling(plant)
    pm = sc.plant(plant)
    shared_output = bool(shared_output and fault_tolerant)
    t2 = Theorem2(pm, vertices, h, tau_m, tau_M, eps_min, trig, sc.sy, shared_output)
    centers = t2.initial_centers(sc.sy)
    kind = (
        ("fault-tolerant" if fault_tolerant else "non-fault-tolerant")
        + (" (shared Cf, Df)" if shared_output else "")
        + (", event-triggered" if trig else ", time-triggered")
    )
    say(
        f"design: {kind}, vertices rho = {vertices}, h = {h * 1e3:g} ms, "
        f"tau in [{tau_m * 1e3:g}, {tau_M * 1e3:g}] ms"
        + (f", eps >= {eps_min:g}" if trig else "")
        + f", solver {solver}"
    )
    where = (rho_bounds, h, tau_m, tau_M, eps_min, trig)
    r = _refine(t2, centers, sc.sw, solver, verbose, max_iter, rtol, say, where)
    assert r.best is not None
    v, lmis, pos, centers = r.best
    # optimal only if every gamma minimization that was kept solved to full accuracy
    status = "optimal"
    if any(status_word(i.status) != "optimal" for i in r.min_infos[: len(r.history)]):
        status = "inaccurate"
    gamma = r.claimed[-1]

    gains_s, gains, worst, implied = _recover_checked(
        pm, sc.sy, sc.su, v, lmis, pos, vertices, tau_m, h + tau_M, trig
    )
    eps, Om_si = _trigger_si(v, sc.sy, trig)
    ctrl = Controller(
        name=name
        or ("ft" if fault_tolerant else "nft")
        + ("-shared" if shared_output else "")
        + ("-tt" if not trig else ""),
        vertices=tuple(
            Vertex(float(rho), *(np.asarray(g_, dtype=float) for g_ in gs))
            for rho, gs in zip(vertices, gains, strict=True)
        ),
        rho_bounds=rho_bounds,
        trigger=Trigger(eps, Om_si if Om_si is not None else np.eye(NY)),  # None iff not trig
        network=Network(float(h), float(tau_m), float(tau_M)),
        gamma=float(gamma),
        plant=plant.to_dict(),
    )
    check_trigger(ctrl.trigger.eps, ctrl.trigger.Omega, NY)
    pts, stab = _check_stable(ctrl, plant, lo, hi)
    an = _recertify(
        ctrl, plant, pts if shared_output else None, vertices, solver, verbose, gamma, say
    )
    total_time = time.perf_counter() - t_start
    used = _used(plant, vertices, where, fault_tolerant, shared_output, an, solver, sc)
    ctrl = _recorded(ctrl, plant, kind, solver, r, status, gamma, an, used)
    say(
        f"done: gamma = {gamma:.4f} (round 1 = Theorem 2 as printed: {r.claimed[0]:.4f}), "
        f"certified {an.gamma:.4f}, eps = {eps:g}, {total_time:.1f} s"
    )
    return _design_result(
        ctrl, r, status, gamma, eps, Om_si, worst, implied, an, stab, used, total_time
    )


def _used(
    plant: QuarterCar,
    vertices: list[float],
    where: tuple[tuple[float, float], float, float, float, float, bool],
    fault_tolerant: bool,
    shared_output: bool,
    an: AnalysisResult,
    solver: str,
    sc: Scaling,
) -> dict[str, Any]:
    """The settings the design used (SI: s, N; the result's `settings`, the file's
    "design" table)."""
    rho_bounds, h, tau_m, tau_M, eps_min, trig = where
    return {
        "plant": plant.to_dict(),
        "rho_bounds": list(rho_bounds),
        "vertices": vertices,
        "h_s": h,
        "tau_m_s": tau_m,
        "tau_M_s": tau_M,
        "eps_min": eps_min if trig else 0.0,
        "fault_tolerant": fault_tolerant,
        "time_triggered": not trig,
        "shared_output": shared_output,
        "certified_rho_points": an.rho_points,
        "solver": solver,
        "scaling": {"tx": sc.tx.tolist(), "su_N": sc.su, "sy": sc.sy.tolist()},
    }


def _design_result(
    ctrl: Controller,
    r: _Rounds,
    status: str,
    gamma: float,
    eps: float,
    Om_si: np.ndarray | None,
    worst: float,
    implied: list[float],
    an: AnalysisResult,
    stab: dict[str, float],
    used: dict[str, Any],
    total_time: float,
) -> DesignResult:
    """The DesignResult of a finished, re-certified design (the last kept round's solve
    statistics, every solve's iterations and time summed)."""
    history, claimed, solves = r.history, r.claimed, r.solves
    final_info = r.min_infos[len(history) - 1]
    assert an.gamma is not None  # _recertify refused otherwise
    return DesignResult(
        controller=ctrl,
        gamma=float(gamma),
        gamma_theorem2=float(claimed[0]),
        gamma_theorem2_min=float(history[0]),
        gamma_certified=float(an.gamma),
        eps=eps,
        Omega=Om_si,
        status=status,
        iterations=len(history),
        solver_iterations=sum(s.iterations for s in solves),
        primal_residual=final_info.primal_residual,
        dual_residual=final_info.dual_residual,
        worst_margin=float(worst),
        implied_theorem1_max_eig=implied,
        solve_time_s=sum(s.solve_time_s for s in solves),
        total_time_s=total_time,
        n_variables=final_info.n_variables,
        n_constraints=final_info.n_constraints,
        lmi_dims=final_info.lmi_dims,
        history=history,
        claimed=claimed,
        solves=solves,
        analysis=an,
        stability=stab,
        settings=used,
        notes=r.notes,
    )


def _recorded(
    ctrl: Controller,
    plant: QuarterCar,
    kind: str,
    solver: str,
    r: _Rounds,
    status: str,
    gamma: float,
    an: AnalysisResult,
    used: dict[str, Any],
) -> Controller:
    """The designed controller with its record: the certificate's source line, the
    description and the design's settings and rounds (the file's "design" table)."""
    history, claimed = r.history, r.claimed
    src = (
        f"can-hil design.synthesis: Theorem 2 ({len(history)} convex-concave rounds, "
        f"{solver}); Theorem 1 certifies gamma <= {an.gamma:.6g}"
    )
    return Controller(
        name=ctrl.name,
        vertices=ctrl.vertices,
        rho_bounds=ctrl.rho_bounds,
        trigger=ctrl.trigger,
        network=ctrl.network,
        gamma=float(gamma),
        gamma_source=src,
        description=f"{kind} retarded DOFC designed with Theorem 2 of the paper (eqs. 37-48)",
        plant=plant.to_dict(),
        extra={
            "design": {
                "gamma_theorem2": claimed[0],
                "gamma_theorem2_min": history[0],
                "gamma_certified": an.gamma,
                "history": history,
                "status": status,
                **used,
            }
        },
    )


def _check_inputs(
    solver: str,
    rho_bounds: tuple[float, float],
    h: float,
    tau_m: float,
    tau_M: float,
    eps_min: float,
    time_triggered: bool,
    max_iter: int,
) -> tuple[str, tuple[float, float], bool]:
    """synthesize()'s settings checked: (solver, rho_bounds as floats, event-triggered);
    InputError / DesignError with one line naming what is wrong."""
    solver = check_solver(solver)
    rho_bounds = (float(rho_bounds[0]), float(rho_bounds[1]))
    settings.check_design_inputs(rho_bounds, h, tau_m, tau_M, eps_min, time_triggered)
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise InputError(f"max_iter must be an integer >= 1, got {max_iter}")
    trig = not time_triggered
    if trig and eps_min >= 1:
        # the e row of Theorem 1 is -(1 - eps^2) Omega + (positive terms): never < 0
        raise DesignError(
            f"trigger constraint set infeasible: eps >= eps_min = {eps_min:g} >= 1 makes the "
            "e-row of the LMIs -(1 - eps^2) Omega + ... >= 0 (with eps >= 1 the trigger may hold "
            "a sample whose error is as large as the signal itself); lower eps_min below 1 (the "
            "paper uses 0.5)",
            "infeasible",
            "trigger",
        )
    return solver, rho_bounds, trig


def _trigger_si(v: dict[str, Any], sy: np.ndarray, trig: bool) -> tuple[float, np.ndarray | None]:
    """The trigger of the solution in SI: (eps (1), Omega (symmetric) or None if
    time-triggered)."""
    eps = 1.0 / float(v["et"].value) if trig else 0.0
    Om_si = None
    if trig:
        Oms = np.diag(1.0 / sy) @ v["Om"].value @ np.diag(1.0 / sy)
        Om_si = (Oms + Oms.T) / 2
    return eps, Om_si


def _check_stable(
    ctrl: Controller, plant: QuarterCar, lo: float, hi: float
) -> tuple[list[float], dict[str, float]]:
    """(c) delay-free stability at the vertices and between them: (the rho points, max real
    part (1/s) at each); DesignError naming the unstable points."""
    pts = sorted({lo, hi, *(r for r in INTERIOR_RHO if lo <= r <= hi)})
    stab = {f"{r:g}": float(delay_free_eigs(ctrl, plant, r).real.max()) for r in pts}
    bad = {k: x for k, x in stab.items() if not x < 0}
    if bad:
        raise _check_failure(
            "(c) delay-free closed loop unstable at rho = "
            + ", ".join(f"{k} (max Re {x:.3g} 1/s)" for k, x in bad.items())
        )
    return pts, stab


def _recertify(
    ctrl: Controller,
    plant: QuarterCar,
    an_pts: list[float] | None,
    vertices: list[float],
    solver: str,
    verbose: bool,
    gamma: float,
    say: Progress,
) -> AnalysisResult:
    """(a) Theorem 1 re-certifies the recovered controller at the claimed gamma; with shared
    Cf, Df the claim covers every rho in the bounds, so an_pts is the grid (else None: the
    vertices).  DesignError when it does not certify."""
    say(f"  re-certifying with Theorem 1 at rho = {an_pts or vertices} ...")
    an = analyze(
        ctrl,
        plant,
        rho_points=an_pts,
        solver=solver,
        verbose=verbose,
        gamma_claim=gamma * (1 + 1e-4),
        progress=say,
    )
    if not an.certified or an.gamma is None:
        raise _check_failure(
            f"(a) Theorem 1 does not certify the recovered controller at gamma = {gamma:.6g} "
            f"({an.status}: {an.message or 'margin <= 0'})"
        )
    return an


@dataclass
class _Rounds:
    """What the convex-concave rounds of `synthesize` leave behind."""

    history: list[float]  # minimized gamma per kept round (SI)
    claimed: list[float]  # verified gamma per kept round
    solves: list[SolveInfo]  # every solve, minimizations and margin problems
    min_infos: list[SolveInfo]  # the gamma minimizations
    notes: list[str]
    best: tuple[dict[str, Any], list[Any], dict[str, Any], Centers] | None


def _refine(
    t2: Theorem2,
    centers: Centers,
    sw: float,
    solver: str,
    verbose: bool,
    max_iter: int,
    rtol: float,
    say: Progress,
    problem: tuple[tuple[float, float], float, float, float, float, bool],
) -> _Rounds:
    """Round 1 is Theorem 2 as printed; each later round moves the Lemma-2 tangent
    points to the previous solution.  Each round minimizes gamma, then backs off
    until a margin point passes our own eigenvalue check.  `problem` (rho bounds,
    h, tau_m, tau_M, eps_min, triggered) only names the failure of round 1."""
    rho_bounds, h, tau_m, tau_M, eps_min, trig = problem
    history: list[float] = []
    solves: list[SolveInfo] = []
    best: tuple[dict[str, Any], list[Any], dict[str, Any], Centers] | None = None
    notes: list[str] = []
    claimed: list[float] = []
    min_infos: list[SolveInfo] = []
    for it in range(1, max_iter + 1):
        info, st, gam, pos = _minimize_round(t2, centers, sw, solver, verbose, it, say)
        solves.append(info)
        min_infos.append(info)
        if st not in ("optimal", "inaccurate") or gam is None:
            if it == 1:
                raise diagnose_failure(
                    st, info, t2, solver, rho_bounds, h, tau_m, tau_M, eps_min, trig
                )
            notes.append(
                f"round {it} {info.solver_status}: refinement stopped, round {it - 1} kept"
            )
            break
        if st != "optimal":
            notes.append(
                f"round {it}: the gamma minimization was inaccurate ({info.solver_status}); "
                "the claimed gamma is still certified, but may not be the minimum"
            )
        # back off and maximize the margin: a strictly feasible point to recover from.
        # The back-off grows until our own eigenvalue check accepts the point.
        good, gc, (vm, lmism, posm), tval, infom = _back_off(
            t2, centers, gam, sw, pos, solver, verbose, it, say, solves
        )
        if not good:
            if it == 1:
                _refuse_round1(t2, info, infom, tval, gam, gc, solver, problem)
            notes.append(f"round {it}: no verified margin point: stopped")
            break
        if claimed and gc > claimed[-1]:
            notes.append(f"round {it} gamma did not improve ({gc:.6g}): stopped")
            break
        history.append(gam)
        claimed.append(gc)
        best = (vm, lmism, posm, centers)
        if len(history) >= 2 and history[-2] - history[-1] < rtol * history[-2]:
            break
        if it == max_iter:
            break
        try:
            centers = t2.next_centers(vm, trig, centers)
        except np.linalg.LinAlgError:
            notes.append("singular R~: refinement stopped")
            break
    return _Rounds(history, claimed, solves, min_infos, notes, best)


def _minimize_round(
    t2: Theorem2,
    centers: Centers,
    sw: float,
    solver: str,
    verbose: bool,
    it: int,
    say: Progress,
) -> tuple[SolveInfo, str, float | None, dict[str, Any]]:
    """Round `it`'s gamma minimization: (its solve, status word, gamma in SI or None, the
    positivity constraints' expressions)."""
    prob, v, lmis, pos = t2.build(centers)
    info = solve_sdp(prob, solver, verbose)
    st = status_word(info.status)
    g = v["g"].value
    ok_st = st in ("optimal", "inaccurate")
    gam = None if g is None or not ok_st else math.sqrt(float(g)) / sw  # SI
    say(
        f"  round {it} minimize: {info.solver_status}, "
        + ("gamma = n/a" if gam is None else f"gamma = {gam:.4f}")
        + f", {info.iterations} it, {info.solve_time_s:.2f} s, "
        f"res prim {info.primal_residual:.1e} dual {info.dual_residual:.1e}"
    )
    if it == 1:
        say(
            f"  problem: {info.n_variables} variables, {info.n_constraints} constraints, "
            f"LMIs {info.lmi_dims}, {info.n_cone_rows} conic rows"
        )
    return info, st, gam, pos


def _back_off(
    t2: Theorem2,
    centers: Centers,
    gam: float,
    sw: float,
    pos: dict[str, Any],
    solver: str,
    verbose: bool,
    it: int,
    say: Progress,
    solves: list[SolveInfo],
) -> tuple[bool, float, tuple[dict[str, Any], list[Any], dict[str, Any]], Any, SolveInfo]:
    """Back off from the minimized gamma and maximize the margin: a strictly feasible
    point to recover from.  The back-off grows (BACKOFFS) until our own eigenvalue check
    accepts the point.  (accepted, gamma tried last (SI), its (variables, LMIs,
    positivity), its margin t or None, its solve); every solve appended to `solves`."""
    big = max(float(np.abs(np.linalg.eigvalsh(np.atleast_2d(e.value))).max()) for e in pos.values())
    good = False
    for bo in BACKOFFS:
        gc = gam * (1 + bo)
        probm, vm, lmism, posm = t2.build(centers, gamma=gc * sw, bound=max(1e3, 10 * big))
        infom = solve_sdp(probm, solver, verbose)
        solves.append(infom)
        tval = vm["t"].value
        # accepted on our own eigenvalue check, not on the solver's word:
        # "AlmostSolved" here only means t is not exactly maximal
        good = tval is not None and float(tval) > 0 and margin_ok(lmism, posm)
        say(
            f"  round {it} margin at gamma = {gc:.4f} (+{bo:.1%}): {infom.solver_status}, t = "
            + ("n/a" if tval is None else f"{float(tval):.2e}")
            + f", {infom.iterations} it, {infom.solve_time_s:.2f} s"
            + (", point verified" if good else ", rejected")
        )
        if good:
            break
    return good, gc, (vm, lmism, posm), tval, infom


def _refuse_round1(
    t2: Theorem2,
    info: SolveInfo,
    infom: SolveInfo,
    tval: Any,
    gam: float,
    gc: float,
    solver: str,
    problem: tuple[tuple[float, float], float, float, float, float, bool],
) -> NoReturn:
    """Round 1 found no verified margin point: DesignError saying whether the solver was
    too inaccurate (a margin it reports that our check rejects) or the LMIs infeasible."""
    rho_bounds, h, tau_m, tau_M, eps_min, trig = problem
    if tval is not None and float(tval) > 0:
        raise DesignError(
            f"Theorem 2 LMIs (37): solver {solver} reports a margin t = {float(tval):.3g} "
            f"at gamma = {gc:.6g}, but the returned point violates the LMIs (our "
            f"eigenvalue check; {infom.solver_status}, residuals prim "
            f"{infom.primal_residual:.1e} dual {infom.dual_residual:.1e}): the solver is "
            "too inaccurate for this problem; use CLARABEL",
            "inaccurate",
            "theorem2",
        )
    tv = "n/a" if tval is None else f"{float(tval):.3g}"
    pre = (
        f"the solver's optimum gamma = {gam:.6g} has no strictly feasible point "
        f"within +{BACKOFFS[-1]:.0%} (max margin t = {tv}, {infom.solver_status}), "
        "so the LMIs are (numerically) infeasible. "
    )
    raise diagnose_failure(
        "infeasible", info, t2, solver, rho_bounds, h, tau_m, tau_M, eps_min, trig, prefix=pre
    )


def _recover_checked(
    pm: dict[str, np.ndarray],
    sy: np.ndarray,
    su: float,
    v: dict[str, Any],
    lmis: list[Any],
    pos: dict[str, Any],
    vertices: list[float],
    tau_m: float,
    eta_M: float,
    trig: bool,
) -> tuple[list[tuple[np.ndarray, ...]], list[tuple[np.ndarray, ...]], float, list[float]]:
    """Checks (d) and (b) of `synthesize` and the recovered gains (scaled, SI)."""
    # (d) finiteness and recovery
    fail = _check_failure
    for k in ("X", "Y", "Q1", "Q2", "R1", "R2", "S") + (("Om", "et") if trig else ()):
        if not np.all(np.isfinite(np.asarray(v[k].value))):
            raise fail(f"(d) solver returned non-finite {k}")
    M = np.eye(NX) - v["Y"].value @ v["X"].value
    condM = float(np.linalg.cond(M))
    if not math.isfinite(condM) or condM > 1e12:
        raise fail(f"(d) I - YX is singular (condition {condM:.3g}): controller not recoverable")
    gains_s = recover(pm, v, vertices)
    gains: list[tuple[np.ndarray, ...]] = []
    for Af, Bf, Cf, Df in gains_s:
        gains.append((Af, Bf, Cf @ np.diag(1.0 / sy), Df * su))  # back to SI
    for j, gs in enumerate(gains):
        for nm, mat in zip(("Af", "Bf", "Cf", "Df"), gs, strict=True):
            if not np.all(np.isfinite(mat)):
                raise fail(f"(d) recovered {nm} of vertex {j + 1} is not finite")

    # (b) our own check of every constraint of the final solve
    maxeig = [max_eig(np.asarray(L.value)) for L in lmis]
    mineig = {
        k: float(np.linalg.eigvalsh(np.atleast_2d(np.asarray(e.value))).min())
        for k, e in pos.items()
    }
    strict = {k: x for k, x in mineig.items() if not k.startswith("[")}
    worst = min(min(-x for x in maxeig), *strict.values())
    rs = mineig["[R2~ S~; S~' R2~]"]
    if max(maxeig) >= 0 or min(strict.values()) <= 0 or rs < -1e-9:
        raise fail(
            f"(b) Theorem-2 LMIs violated at the returned values: max eig Psi = "
            f"{max(maxeig):.3e}, min eig of the '> 0' constraints = {min(strict.values()):.3e}, "
            f"[R2~ S~; S~' R2~] min eig {rs:.3e}"
        )
    implied = implied_theorem1(pm, v, gains_s, vertices, tau_m, eta_M, trig)
    if max(implied) >= 0:
        raise fail(
            "(b) the Theorem-1 matrix at the P, Q, R, S implied by eqs. 39-43 is not negative "
            f"definite (max eig {max(implied):.3e}): derivation or recovery error"
        )
    return gains_s, gains, float(worst), implied


def _check_failure(msg: str) -> DesignError:
    return DesignError(f"design verification failed: {msg}", "check_failed", "verification")
