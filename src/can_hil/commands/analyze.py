"""`can-hil analyze`: Theorem 1 certification of a controller file.

Default: the Wirtinger-based certificate over the whole rho range
(`design/certify/certificate.py`, docs/comfort.md); `--method jensen` is the paper's
Theorem 1 with the same rho treatment; `--method theorem1` the original
cvxpy analysis at chosen rho points (`design/certify/theorem1.py`).

Exit codes: 0 certified (the scope says over which rho set), 1 not certified
or refused (unstable loop), 2 bad input (InputError, printed by cli.main).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from can_hil import jsonsafe
from can_hil.commands.output import (
    describe_certificate,
    describe_interval,
    describe_sampled,
    err,
    fmt_omega,
)
from can_hil.design import settings
from can_hil.design.settings import GAMMA_UNIT
from can_hil.errors import InputError


def _fmt_eigs(ev: list[complex]) -> str:
    parts = []
    seen = set()
    for z in ev:
        key = (round(z.real, 6), round(abs(z.imag), 6))
        if key in seen:
            continue
        seen.add(key)
        parts.append(f"{z.real:.4g}" + (f" ± {abs(z.imag):.4g}j" if abs(z.imag) > 1e-9 else ""))
    return ", ".join(parts) + " (1/s)"


def add_subparser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `analyze`: Theorem 1 certification of a controller file."""
    p = subparsers.add_parser(
        "analyze",
        help="certify a controller's H-infinity level with Theorem 1",
        description="Theorem 1 (eqs. 21-22) for a given controller: the smallest gamma it "
        "certifies, and the delay-free closed-loop eigenvalues at rho = lower bound, "
        "midpoint and 1.  Exit code 0 if certified, 1 if not.",
    )
    p.add_argument("controller", metavar="CONTROLLER", help="controller file path, or 'paper'")
    p.add_argument(
        "--method",
        choices=("wirtinger", "jensen", "theorem1", "sampled"),
        default="wirtinger",
        help="wirtinger (default: Wirtinger + reciprocally convex bound, over the rho range), "
        "jensen (the paper's Theorem 1 blocks, same rho treatment), theorem1 (the original "
        "cvxpy analysis at --rho points) or sampled (the loop as it runs: fixed step, "
        "sampling, in-order step delays and the trigger's two branches; design/certify/sampled.py)",
    )
    p.add_argument(
        "--dt",
        type=float,
        default=0.001,
        help="sampled: the loop's fixed step, s (default 0.001, the simulator's and ECUs'); "
        "must divide h, tau_m and tau_M",
    )
    p.add_argument(
        "--dense",
        type=int,
        default=11,
        help="sampled: rho values of the dense check inside each piece (default 11)",
    )
    p.add_argument(
        "--pieces",
        action="store_true",
        help="sampled: the interval in pieces (a storage function affine in rho per piece, "
        "dense check inside); default: each grid rho on its own (grid points only)",
    )
    p.add_argument(
        "--interval",
        action="store_true",
        help="sampled: every rho in the range at once, exact (one storage function per gain "
        "piece, LMIs at two gains each; a gain-scheduled DOFC: vertices sharing Af, Bf = 0, "
        "Cf, parallel Df, as the comfort designs are); needs --gamma",
    )
    p.add_argument(
        "--start-pieces",
        dest="pieces_n",
        type=int,
        default=1,
        help="sampled --interval: start from this many equal pieces of the gain range (default 1)",
    )
    p.add_argument(
        "--gamma",
        type=float,
        help="sampled: certify this gamma with the largest margin instead of minimizing "
        "gamma (better conditioned over several rho)",
    )
    p.add_argument(
        "--rho-grid",
        type=int,
        default=5,
        help="wirtinger/jensen: rho values sharing one certificate (default 5, vertices "
        "included); a dense re-check at 201 rho follows",
    )
    p.add_argument("--eps", type=float, help="trigger threshold to certify (default: the file's)")
    p.add_argument(
        "--omega-free",
        action="store_true",
        help="let Omega be any positive definite matrix (default: the file's, up to scale)",
    )
    p.add_argument(
        "--rho",
        type=float,
        action="append",
        help="theorem1: impose the LMIs at this rho (repeat; default: the controller's vertices)",
    )
    p.add_argument(
        "--interior",
        action="store_true",
        help="theorem1: also at rho = 0.2, 0.4, ..., 1 inside the bounds (interpolated gains)",
    )
    p.add_argument(
        "--solver",
        help="wirtinger/jensen: IPM (default, design/solver/lmisolve.py) or CLARABEL; "
        "theorem1: CLARABEL (default) or SCS",
    )
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--verbose", action="store_true", help="solver logs")
    p.set_defaults(func=run)
    return p


def run(a: argparse.Namespace) -> int:
    from can_hil.control.controller import load
    from can_hil.design.certify import theorem1
    from can_hil.design.solver import sdp

    if a.controller == "passive":
        raise InputError("'passive' has no controller to analyze: use paper or a file path")
    ctrl = load(a.controller)
    assert ctrl is not None
    if a.eps is not None and not (math.isfinite(a.eps) and a.eps >= 0):
        raise InputError(f"--eps must be >= 0, got {a.eps}")
    if a.method == "sampled":
        return _run_sampled(a, ctrl)
    if a.method != "theorem1":
        return _run_certify(a, ctrl)
    pts = None
    if a.rho or a.interior:
        pts = list(a.rho) if a.rho else [v.rho for v in ctrl.vertices]
        if a.interior:
            lo, hi = ctrl.rho_bounds
            pts += [r for r in sdp.INTERIOR_RHO if lo <= r <= hi]
        pts = sorted(set(pts))
    say = (lambda m: None) if a.quiet else err
    say(f"analyze {ctrl.name!r}: Theorem 1 at rho = {pts or [v.rho for v in ctrl.vertices]}")
    res = theorem1.analyze(
        ctrl,
        eps=a.eps,
        Omega="free" if a.omega_free else None,
        rho_points=pts,
        solver=a.solver or settings.SOLVER,
        verbose=a.verbose,
        progress=say,
    )
    if a.json:
        d = res.to_dict()
        d["gamma_file"] = ctrl.gamma
        d["gamma_source"] = ctrl.gamma_source
        print(jsonsafe.dumps(d))
        return 0 if res.certified else 1
    s = res.solve
    gam = "none" if res.gamma is None else f"{res.gamma:.4f} {GAMMA_UNIT}"
    lines = [
        f"controller:        {ctrl.name} ({len(ctrl.vertices)} vertex(es), rho bounds "
        f"{list(ctrl.rho_bounds)}, h = {ctrl.network.h * 1e3:g} ms, tau in "
        f"[{ctrl.network.tau_m * 1e3:g}, {ctrl.network.tau_M * 1e3:g}] ms)",
        f"status:            {res.status}",
        f"certified:         {'yes' if res.certified else 'no'}"
        + (f"  ({res.message})" if res.message else ""),
        f"gamma certified:   {gam}  [file claims "
        + ("none" if ctrl.gamma is None else f"{ctrl.gamma:.4f}")
        + "]",
        f"eps:               {res.eps:.6g} (1), Omega {res.omega_mode}: "
        + fmt_omega(res.Omega, res.eps),
        f"LMIs at rho:       {res.rho_points}; max eig Phi "
        + (
            ", ".join(f"{x:.3e}" for x in res.lmi_max_eig.get("Phi", []))
            if res.lmi_max_eig
            else "n/a"
        )
        + (f"; worst margin {res.worst_margin:.3e}" if res.worst_margin is not None else ""),
    ]
    if s is not None:
        lines += [
            f"solver:            {s.solver}, {s.iterations} iterations in {res.n_solves} solves, "
            f"final {s.solver_status}, residuals prim {s.primal_residual:.2e} "
            f"dual {s.dual_residual:.2e} (solver-reported)",
            f"solve time:        {s.solve_time_s:.2f} s",
            f"problem size:      {s.n_variables} variables, {s.n_constraints} constraints, "
            f"LMI sizes {s.lmi_dims}",
        ]
    for k, ev in res.eigs.items():
        lines.append(
            f"eig rho = {k:<5}    {'stable' if res.stable[k] else 'UNSTABLE'}: {_fmt_eigs(ev)}"
        )
    print("\n".join(lines))
    return 0 if res.certified else 1


def _run_certify(a: argparse.Namespace, ctrl: Any) -> int:
    from can_hil.design.certify.certificate import certify

    say = (lambda m: None) if a.quiet else err
    say(
        f"analyze {ctrl.name!r}: {a.method} certificate over rho in {list(ctrl.rho_bounds)} "
        f"(grid {a.rho_grid} + dense re-check 201)"
    )
    if a.rho_grid < 2:
        raise InputError(f"--rho-grid must be >= 2 (both vertices), got {a.rho_grid}")
    r = certify(
        ctrl,
        eps=a.eps,
        Omega="free" if a.omega_free else None,
        rho_grid=a.rho_grid,
        method=a.method,
        solver=a.solver or "IPM",
    )
    return _report(a, ctrl, r, describe_certificate)


def _run_sampled(a: argparse.Namespace, ctrl: Any) -> int:
    from can_hil.design.certify.sampled import certify_sampled

    say = (lambda m: None) if a.quiet else err
    if a.rho_grid < 2:
        raise InputError(f"--rho-grid must be >= 2 (both vertices), got {a.rho_grid}")
    if not (math.isfinite(a.dt) and 0 < a.dt <= ctrl.network.h):
        raise InputError(f"--dt must be in (0, h = {ctrl.network.h:g}] s, got {a.dt}")
    if a.dense < 0:
        raise InputError(f"--dense must be >= 0, got {a.dense}")
    for name, v in (
        ("h", ctrl.network.h),
        ("tau_m", ctrl.network.tau_m),
        ("tau_M", ctrl.network.tau_M),
    ):
        if abs(round(v / a.dt) * a.dt - v) > 1e-9 * max(v, 1e-12) + 1e-12:
            raise InputError(f"--dt {a.dt:g} s does not divide {name} = {v:g} s")
    if a.gamma is not None and not (math.isfinite(a.gamma) and a.gamma > 0):
        raise InputError(f"--gamma must be > 0, got {a.gamma}")
    if (a.pieces or a.interval) and a.gamma is None:
        raise InputError(
            f"--{'interval' if a.interval else 'pieces'} needs --gamma (it certifies a given "
            "gamma with the largest margin; minimizing it over several rho is numerically "
            "ill-posed)"
        )
    if a.pieces and a.interval:
        raise InputError("--pieces and --interval are two ways to the interval: choose one")
    from can_hil.design.certify.sampled import step_loop
    from can_hil.model.plant import QuarterCar

    step_loop(ctrl, QuarterCar(), ctrl.rho_bounds[0], a.dt)  # refuses a retarded DOFC now
    if a.interval:
        from dataclasses import replace

        from can_hil.design.certify.sampled_interval import certify_interval

        if a.eps is not None:
            ctrl = replace(ctrl, trigger=replace(ctrl.trigger, eps=a.eps))
        say(
            f"analyze {ctrl.name!r}: sampled certificate at step {a.dt * 1e3:g} ms for every "
            f"rho in {list(ctrl.rho_bounds)} at gamma {a.gamma:g} {GAMMA_UNIT}"
        )
        ri = certify_interval(ctrl, a.gamma, dt=a.dt, n_dense=201, pieces=a.pieces_n, progress=say)
        return _report(a, ctrl, ri, describe_interval)
    say(
        f"analyze {ctrl.name!r}: sampled certificate at step {a.dt * 1e3:g} ms over rho in "
        f"{list(ctrl.rho_bounds)} ("
        + (
            f"pieces between {a.rho_grid} rho, dense check {a.dense} inside each)"
            if a.pieces
            else f"{a.rho_grid} rho, each on its own)"
        )
    )
    r = certify_sampled(
        ctrl,
        rho_grid=a.rho_grid,
        eps=a.eps,
        dense=a.dense,
        dt=a.dt,
        progress=say,
        gamma=a.gamma,
        pieces=a.pieces,
    )
    return _report(a, ctrl, r, describe_sampled)


def _report(a: argparse.Namespace, ctrl: Any, r: Any, describe: Any) -> int:
    """Print a certificate result (JSON or lines) and return the exit code (0 certified)."""
    if a.json:
        d = r.to_dict()
        d["gamma_file"] = ctrl.gamma
        d["gamma_source"] = ctrl.gamma_source
        print(jsonsafe.dumps(d, default=float))
    else:
        net = ctrl.network
        print(
            f"controller:        {ctrl.name} ({len(ctrl.vertices)} vertex(es), rho bounds "
            f"{list(ctrl.rho_bounds)}, h = {net.h * 1e3:g} ms, tau in "
            f"[{net.tau_m * 1e3:g}, {net.tau_M * 1e3:g}] ms)"
        )
        print("\n".join(describe(r)))
    return 0 if r.certified else 1
