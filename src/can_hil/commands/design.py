"""`can-hil design`: comfort-weighted H2 design (default) or Theorem 2 synthesis.

`--objective comfort` (default, `design/synthesis/comfort.py`): Wk-weighted H2 controller,
reduced to 4 states, limits checked in simulation, then certified
(`design/certify/certificate.py`); the file records the certificate's scope and gamma, or
"not certified".  `--objective paper`: the paper's Theorem 2 (`design/synthesis/synthesize.py`),
so Table 2 stays reproducible.

Progress goes to stderr; the result goes to stdout (text, or one JSON object with
--json).  Exit codes: EPILOG.  A comfort design its certificate does not certify is
written only with --keep-uncertified, and then marked ("certified": false).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from can_hil.commands.output import (
    describe_certificate,
    describe_interval,
    describe_sampled,
    err,
    fmt_omega,
)
from can_hil.design import settings
from can_hil.design.settings import GAMMA_UNIT
from can_hil.model.plant import QuarterCar

#: Exit status of a design the certificate does not certify (--help epilog).
EXIT_NOT_CERTIFIED = 4
#: tau_M above this many sampling periods is out of proportion (a warning, not refused).
TAU_M_PER_H_WARN = 10.0

EPILOG = f"""\
exit status:
  0  designed and certified; written to --out if given
  1  the design failed (infeasible limits, the solver, Theorem 1 refusing it)
  2  bad input (refused before anything ran)
  {EXIT_NOT_CERTIFIED}  designed but not certified (the certificate refused it, or
     --cert-method none): not written, unless --keep-uncertified, which writes it
     marked "certified": false
"""

#: The design options as the library's messages should name them.
OPTION_NAMES = {
    "h": "--h",
    "tau_m": "--tau-min",
    "tau_M": "--tau-max",
    "rho_min": "--rho-min",
    "rho_max": "--rho-max",
    "eps_min": "--eps-min",
    "time_triggered": "--time-triggered",
}


def _plant_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("plant (Table 1 defaults)")
    table1 = QuarterCar()
    for name, what in (
        ("ms", "sprung mass (kg)"),
        ("mu", "unsprung mass (kg)"),
        ("ks", "suspension stiffness (N/m)"),
        ("kt", "tyre stiffness (N/m)"),
        ("cs", "suspension damping (Ns/m)"),
        ("ct", "tyre damping (Ns/m)"),
    ):
        g.add_argument(f"--{name}", type=float, default=getattr(table1, name), help=what)


def add_subparser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `design`: Theorem 2 synthesis, verified, written as a controller file."""
    p = subparsers.add_parser(
        "design",
        help="design the event-triggered DOFC (comfort H2, or the paper's Theorem 2)",
        description="--objective comfort (default): ISO 2631-1 Wk-weighted H2 controller "
        "(quarter car + Wk + Pade data age, two Riccati equations, balanced truncation to 4 "
        "states, re-optimized), r raised until the force, travel and tyre-load limits hold "
        "in simulation, then the Wirtinger certificate over the rho range. "
        "--objective paper: Theorem 2 (eqs. 37-38) as an SDP, refined by convex-concave "
        "rounds; written only after Theorem 1 re-certifies it.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", help="controller file to write (JSON); omit to only report")
    p.add_argument(
        "--keep-uncertified",
        action="store_true",
        help="write --out even when the certificate does not certify the controller (marked "
        f'"certified": false; the exit status is still {EXIT_NOT_CERTIFIED})',
    )
    p.add_argument(
        "--objective",
        choices=("comfort", "paper"),
        default="comfort",
        help="comfort (default: Wk-weighted H2, docs/comfort.md) or paper (Theorem 2)",
    )
    g = p.add_argument_group("comfort objective")
    g.add_argument(
        "--weights",
        metavar="JSON",
        help='H2 weights as a JSON object, e.g. \'{"q_v": 150, "r": 1e-6}\' (keys and SI '
        "units: design/synthesis/comfort.py H2Weights; default: the certified default "
        "controller's)",
    )
    g.add_argument("--eps", type=float, default=0.3, help="trigger threshold (1, default 0.3)")
    g.add_argument(
        "--omega22",
        type=float,
        default=3e4,
        help="trigger Omega = diag(1 s^4/m^2, OMEGA22 1/m^2) (default 3e4)",
    )
    g.add_argument("--force-limit", type=float, default=3000.0, help="max |uf| (N, default 3000)")
    g.add_argument("--zmax", type=float, default=0.04, help="max suspension travel (m, 0.04)")
    g.add_argument(
        "--tyre-limit", type=float, default=1.0, help="max normalized tyre load (1, default 1)"
    )
    g.add_argument("--no-refine", action="store_true", help="balanced truncation only (faster)")
    g.add_argument(
        "--max-rounds",
        type=int,
        default=12,
        help="limit rounds (r x1.4 each) before the binding limit is reported (default 12)",
    )
    g.add_argument(
        "--cert-method",
        choices=("wirtinger", "jensen", "sampled", "none"),
        default="wirtinger",
        help="certificate run at the end (default wirtinger; sampled: the loop as it runs at "
        "1 ms, design/certify/sampled.py, minutes; none: record 'not certified')",
    )
    g.add_argument("--rho-grid", type=int, default=5, help="certificate rho grid (default 5)")
    g.add_argument(
        "--cert-gamma",
        type=float,
        help="sampled: certify this gamma ((m/s^2|m)/(m/s)) for every rho in the range at "
        "once (exact, design/certify/sampled_interval.py) instead of each --rho-grid point on "
        "its own",
    )
    g.add_argument(
        "--cert-pieces",
        type=int,
        default=1,
        help="with --cert-gamma: start from this many equal pieces of the gain range "
        "(default 1: one storage function for the whole range if it exists)",
    )
    _plant_args(p)
    p.add_argument(
        "--rho-min", type=float, default=settings.RHO_MIN, help="lowest actuator effectiveness (1)"
    )
    p.add_argument(
        "--rho-max", type=float, default=settings.RHO_MAX, help="highest actuator effectiveness (1)"
    )
    p.add_argument("--h", type=float, default=settings.H, help="sampling period (s)")
    p.add_argument(
        "--tau-min", type=float, default=settings.TAU_MIN, help="network delay lower bound (s)"
    )
    p.add_argument(
        "--tau-max", type=float, default=settings.TAU_MAX, help="network delay upper bound (s)"
    )
    p.add_argument(
        "--eps-min", type=float, default=settings.EPS_MIN, help="trigger threshold bound eps0 (1)"
    )
    p.add_argument(
        "--solver",
        help="paper: CLARABEL (default) or SCS; comfort: the certificate's IPM (default) or "
        "CLARABEL",
    )
    p.add_argument("--no-fault-tolerant", action="store_true", help="single vertex rho = rho_max")
    p.add_argument("--time-triggered", action="store_true", help="eps = 0: send every sample")
    p.add_argument(
        "--shared-output",
        action="store_true",
        help="one Cf, Df for both vertices (beyond the paper): certified for every rho in "
        "the bounds, not only at the vertices",
    )
    p.add_argument(
        "--max-iter", type=int, default=settings.MAX_ITER, help="convex-concave rounds (1 = paper)"
    )
    p.add_argument("--name", help="controller name stored in the file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--verbose", action="store_true", help="solver logs")
    p.set_defaults(func=run)
    return p


def _plant(a: argparse.Namespace) -> QuarterCar:
    return QuarterCar(ms=a.ms, mu=a.mu, ks=a.ks, kt=a.kt, cs=a.cs, ct=a.ct)


def run(a: argparse.Namespace) -> int:
    from can_hil.design.solver import sdp
    from can_hil.design.synthesis import synthesize

    plant = _plant(a)
    settings.check_design_inputs(
        (a.rho_min, a.rho_max),
        a.h,
        a.tau_min,
        a.tau_max,
        a.eps_min,
        a.time_triggered,
        names=OPTION_NAMES,
    )
    say = (lambda m: None) if a.quiet else err
    if a.tau_max > TAU_M_PER_H_WARN * a.h:  # said even with --quiet: the input is suspect
        err(
            f"can-hil design: warning: --tau-max {a.tau_max:g} s is {a.tau_max / a.h:.0f} "
            f"sampling periods (--h {a.h:g} s); more than {TAU_M_PER_H_WARN:g} is out of "
            "proportion (seconds meant as milliseconds?)"
        )
    if a.objective == "comfort":
        return _run_comfort(a, plant, say)
    try:
        res = synthesize.synthesize(
            plant,
            rho_bounds=(a.rho_min, a.rho_max),
            h=a.h,
            tau_m=a.tau_min,
            tau_M=a.tau_max,
            eps_min=a.eps_min,
            fault_tolerant=not a.no_fault_tolerant,
            time_triggered=a.time_triggered,
            shared_output=a.shared_output,
            solver=a.solver or settings.SOLVER,
            verbose=a.verbose,
            max_iter=a.max_iter,
            name=a.name,
            progress=say,
        )
    except sdp.DesignError as exc:
        if a.json:
            print(
                json.dumps(
                    {
                        "status": exc.status,
                        "constraint_set": exc.constraint_set,
                        "error": str(exc),
                        "gamma": None,
                        "eps": None,
                        "solve_time_s": None,
                    }
                )
            )
        err(f"can-hil design: {exc.status}: {exc}")
        return 1
    if a.out:
        res.controller.save(a.out)
    if a.json:
        d = res.to_dict()
        d["out"] = a.out
        d["controller_sha256"] = res.controller.sha256()
        print(json.dumps(d))
        return 0
    an = res.analysis
    lines = [
        f"status:            {res.status}"
        + ("" if res.status == "optimal" else "  (gamma certified; its minimality is not)"),
        f"gamma (claimed):   {res.gamma:.4f} {GAMMA_UNIT}  [Theorem 2, {res.iterations} rounds]",
        f"gamma Theorem 2:   {res.gamma_theorem2:.4f} {GAMMA_UNIT}  [round 1, paper's "
        f"Lemma-2 points; solver minimum {res.gamma_theorem2_min:.4f}; paper: 75.69]",
        f"gamma certified:   {res.gamma_certified:.4f} {GAMMA_UNIT}  [Theorem 1 on the "
        f"recovered controller, {an.status}]",
        f"eps:               {res.eps:.6g} (1)",
        f"Omega:             {fmt_omega(res.Omega, res.eps)}",
        f"solver:            {res.settings['solver']}, {res.solver_iterations} iterations in "
        f"{len(res.solves)} solves, final residuals prim {res.primal_residual:.2e} "
        f"dual {res.dual_residual:.2e} (solver-reported)",
        f"worst LMI margin:  {res.worst_margin:.3e} (scaled units, > 0 required)",
        f"solve time:        {res.solve_time_s:.2f} s (Theorem 2), {res.total_time_s:.2f} s total",
        f"problem size:      {res.n_variables} variables, {res.n_constraints} constraints, "
        f"LMI sizes {res.lmi_dims}",
        "delay-free max Re: "
        + ", ".join(f"rho {k}: {v:.4g} 1/s" for k, v in res.stability.items()),
    ]
    lines += [f"note: {n}" for n in res.notes]
    lines.append(f"written:           {a.out}" if a.out else "written:           (no --out)")
    print("\n".join(lines))
    return 0


def _run_comfort(a: argparse.Namespace, plant: QuarterCar, say: Any) -> int:
    from dataclasses import fields

    from can_hil.control.controller import Network
    from can_hil.design.certify.certificate import certify
    from can_hil.design.synthesis import comfort
    from can_hil.errors import InputError

    t0 = time.perf_counter()
    kw: dict[str, Any] = {}
    if a.weights:
        try:
            kw = json.loads(a.weights)
        except json.JSONDecodeError as exc:
            raise InputError(f"--weights is not JSON: {exc}") from None
        names = {f.name for f in fields(comfort.H2Weights)}
        if not isinstance(kw, dict) or set(kw) - names:
            raise InputError(f"--weights keys must be among {sorted(names)}")
    if not (0 <= a.eps < 1):
        raise InputError(f"--eps must lie in [0, 1), got {a.eps}")
    if not a.omega22 > 0:
        raise InputError(f"--omega22 must be > 0, got {a.omega22}")
    w = comfort.H2Weights(**{**kw, **({"refine": False} if a.no_refine else {})})
    if a.max_rounds < 1:
        raise InputError(f"--max-rounds must be >= 1, got {a.max_rounds}")
    if a.cert_gamma is not None and (
        a.cert_method != "sampled" or not (math.isfinite(a.cert_gamma) and a.cert_gamma > 0)
    ):
        raise InputError(
            f"--cert-gamma needs --cert-method sampled and a gamma > 0, got {a.cert_gamma}"
        )
    lim = comfort.Limits(
        uf_max=a.force_limit, zmax=a.zmax, tyre_max=a.tyre_limit, max_rounds=a.max_rounds
    )
    name = a.name or (a.out.rsplit("/", 1)[-1].removesuffix(".json") if a.out else "comfort")
    say(f"design {name!r}: comfort H2 (Wk), eps {a.eps:g}, Omega22 {a.omega22:g} 1/m^2")
    try:
        ctrl, log = comfort.design(
            plant,
            w,
            lim,
            eps=a.eps,
            Omega=np.diag([1.0, a.omega22]),
            rho_bounds=(a.rho_min, a.rho_max),
            network=Network(a.h, a.tau_min, a.tau_max),
            name=name,
            progress=say,
        )
    except InputError as exc:
        if a.json:
            print(json.dumps({"status": "infeasible", "error": str(exc), "gamma": None}))
        err(f"can-hil design: {exc}")
        return 1
    t_design = time.perf_counter() - t0
    cert = None
    from dataclasses import replace

    if a.cert_method == "sampled":
        return _finish_sampled(a, ctrl, log, t0, t_design, say)
    if a.cert_method != "none":
        say(f"certificate: {a.cert_method}, rho grid {a.rho_grid} + dense re-check 201 ...")
        cert = certify(ctrl, rho_grid=a.rho_grid, method=a.cert_method, solver=a.solver or "IPM")

    if cert is not None and cert.certified:
        src = f"design.certify {cert.method}, scope {cert.scope}"
        ctrl = replace(ctrl, gamma=cert.gamma, gamma_source=src)
    ctrl.extra["certificate"] = (
        {"scope": "not certified", "message": "no certificate run (--cert-method none)"}
        if cert is None
        else {
            "method": cert.method,
            "scope": cert.scope if cert.certified else "not certified",
            "gamma": cert.gamma,
            "message": cert.message,
            "lmi_max_eig_dense": cert.lmi_max_eig,
            "time_s": cert.timing.get("total_s"),
        }
    )
    lines = describe_certificate(cert) if cert is not None else ["certified:         not run"]
    return _finish(a, ctrl, log, t0, t_design, lines)


def _finish_sampled(
    a: argparse.Namespace, ctrl: Any, log: dict[str, Any], t0: float, t_design: float, say: Any
) -> int:
    """The comfort design's end with the sampled certificate (design/certify/sampled.py)."""

    from can_hil.design.certify.sampled import certify_sampled

    if a.cert_gamma is not None:
        return _finish_interval(a, ctrl, log, t0, t_design, say)
    say(f"certificate: sampled at 1 ms, {a.rho_grid} rho each on its own (about a minute each) ...")
    cert = certify_sampled(ctrl, rho_grid=a.rho_grid, progress=say)
    # the scope says what holds: "grid points only" is no guarantee between those rho
    ctrl = _record_sampled(
        ctrl,
        cert,
        "design.sampled",
        "sampled",
        rho=[c.rho for c in cert.per_rho],
        gamma_per_rho=[c.gamma for c in cert.per_rho],
        dense_worst=cert.dense_worst,
    )
    return _finish(a, ctrl, log, t0, t_design, describe_sampled(cert))


def _record_sampled(ctrl: Any, cert: Any, source: str, method: str, **fields: Any) -> Any:
    """The controller with a sampled certificate recorded (gamma only if certified)."""
    from dataclasses import replace

    if cert.certified:
        ctrl = replace(ctrl, gamma=cert.gamma, gamma_source=f"{source}, scope {cert.scope}")
    ctrl.extra["certificate"] = {
        "method": method,
        "scope": cert.scope if cert.certified else "not certified",
        "gamma": cert.gamma if cert.certified else None,
        "message": cert.message,
        "dt_s": cert.dt,
        "eps": cert.eps,
        **fields,
        "time_s": cert.time_s,
    }
    return ctrl


def _finish_interval(
    a: argparse.Namespace, ctrl: Any, log: dict[str, Any], t0: float, t_design: float, say: Any
) -> int:
    """The comfort design's end with the sampled certificate over the whole rho range."""

    from can_hil.design.certify.sampled_interval import certify_interval

    say(f"certificate: sampled at 1 ms, every rho at once at gamma {a.cert_gamma:g} (minutes) ...")
    cert = certify_interval(ctrl, a.cert_gamma, pieces=a.cert_pieces, progress=say)
    ctrl = _record_sampled(
        ctrl,
        cert,
        "design.sampled_interval",
        "sampled-interval",
        g_range=list(cert.g_range),
        pieces=cert.pieces,
        lmi_max_eig=cert.max_eig,
        dense_rho=cert.dense_rho,
        dense_worst=cert.dense_worst,
    )
    return _finish(a, ctrl, log, t0, t_design, describe_interval(cert))


def _finish(
    a: argparse.Namespace,
    ctrl: Any,
    log: dict[str, Any],
    t0: float,
    t_design: float,
    cert_lines: list[str],
) -> int:
    """The comfort design's end: write the file (an uncertified one only with
    --keep-uncertified, marked), then JSON or the report lines; the exit status."""
    total = time.perf_counter() - t0
    cert = ctrl.extra["certificate"]
    certified = cert.get("scope") != "not certified"
    ctrl.extra["certified"] = certified
    written = a.out if a.out and (certified or a.keep_uncertified) else None
    if written:
        ctrl.save(written)
    rc = 0 if certified else EXIT_NOT_CERTIFIED
    if not certified:
        kept = (
            f"written to {a.out} marked not certified"
            if written
            else (f"not written to {a.out} (--keep-uncertified writes it)" if a.out else "")
        )
        err(
            f"can-hil design: not certified: {cert.get('message') or 'no certificate'}"
            + (f"; {kept}" if kept else "")
            + f"; exit status {EXIT_NOT_CERTIFIED}"
        )
    if a.json:
        print(
            json.dumps(
                {
                    "status": "ok" if certified else "not certified",
                    "certified": certified,
                    "out": written,
                    "certificate": ctrl.extra["certificate"],
                    "design_time_s": t_design,
                    "total_time_s": total,
                    "rounds": log["rounds"],
                    "controller_sha256": ctrl.sha256(),
                },
                default=float,
            )
        )
        return rc
    lines = [f"objective:         comfort (Wk-weighted H2), {len(log['rounds'])} round(s)"]
    lines += cert_lines
    lines += [
        f"design time:       {t_design:.2f} s (H2 + reduction + limit checks), "
        f"{total:.2f} s with the certificate",
        "written:           "
        + (written or ("(not certified: not written)" if a.out else "(no --out)")),
    ]
    print("\n".join(lines))
    return rc
