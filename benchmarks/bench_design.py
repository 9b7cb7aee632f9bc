"""Design times in the same run: the comfort design vs Theorem 2, and CLARABEL vs SCS.

    python benchmarks/bench_design.py            # comfort vs Theorem 2 end to end, then the
                                                 # Theorem-2 SDP (round 1) with each solver
    python benchmarks/bench_design.py --full     # also the whole verified synthesize() on SCS
    python benchmarks/bench_design.py --no-methods   # only the solver comparison

Part 0 times each method end to end as `can-hil design` runs it: the comfort design
(design.synthesis.comfort.design with the default weights and limits, then the Wirtinger
certificate, design.certify.certificate, grid 5 + dense re-check, IPM solver; and the same
certificate with CLARABEL if --clarabel-cert) against Theorem 2
(synthesize.synthesize with the default settings, CLARABEL, up to 10 convex-concave
rounds and the Theorem-1 re-certification), and prints the ratio.

Part 1 solves the identical cvxpy problem (Table 1, h = 20 ms, tau in
[10, 50] ms, rho in [0.2, 1], eps >= 0.5, the paper's Lemma-2 tangent
points) with each solver and prints wall time (s), iterations, residuals,
the gamma reached and the time ratio.  Part 2 (--full) times
synthesize.synthesize(max_iter=N) end to end -- margin back-off, recovery,
checks and the Theorem-1 re-certification all run on the chosen solver --
and prints the claimed and certified gamma, or the error if a solver
cannot deliver a verified controller.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from can_hil.design.solver import sdp
from can_hil.design.synthesis import synthesize, theorem2
from can_hil.model.plant import QuarterCar

UNIT = "(m/s^2|m)/(m/s)"


def sdp_once(solver: str) -> dict:
    plant = QuarterCar()
    sc = sdp.plant_scaling(plant)
    t2 = theorem2.Theorem2(sc.plant(plant), [1.0, 0.2], 0.02, 0.01, 0.05, 0.5, True, sc.sy)
    prob, v, _, _ = t2.build(t2.initial_centers(sc.sy))
    t0 = time.perf_counter()
    info = sdp.solve_sdp(prob, solver)
    wall = time.perf_counter() - t0
    g = v["g"].value
    return {
        "solver": solver,
        "status": info.status,
        "solver_status": info.solver_status,
        "iterations": info.iterations,
        "primal_residual": info.primal_residual,
        "dual_residual": info.dual_residual,
        "time_s": wall,
        "gamma": None if g is None else float(g) ** 0.5 / sc.sw,
    }


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def full_once(solver: str, max_iter: int) -> dict:
    t0 = time.perf_counter()
    try:
        r = synthesize.synthesize(solver=solver, max_iter=max_iter, progress=_progress)
        out = {
            "ok": True,
            "status": r.status,
            "gamma": r.gamma,
            "gamma_certified": r.gamma_certified,
            "rounds": r.iterations,
        }
    except sdp.DesignError as exc:
        out = {"ok": False, "status": exc.status, "error": str(exc)}
    out.update(solver=solver, time_s=time.perf_counter() - t0)
    return out


def methods_once(clarabel_cert: bool) -> dict:
    from can_hil.design.certify.certificate import certify
    from can_hil.design.synthesis import comfort

    out: dict = {}
    t0 = time.perf_counter()
    ctrl, _ = comfort.design(progress=_progress)
    t1 = time.perf_counter()
    cert = certify(ctrl, rho_grid=5)
    t2 = time.perf_counter()
    out["comfort"] = {
        "design_s": t1 - t0,
        "certificate_s": t2 - t1,
        "time_s": t2 - t0,
        "scope": cert.scope,
        "gamma": cert.gamma,
    }
    if clarabel_cert:
        t3 = time.perf_counter()
        cc = certify(ctrl, rho_grid=5, solver="CLARABEL")
        out["comfort_certificate_clarabel"] = {
            "time_s": time.perf_counter() - t3,
            "scope": cc.scope,
            "gamma": cc.gamma,
        }
    t0 = time.perf_counter()
    r = synthesize.synthesize(progress=_progress)
    out["theorem2"] = {
        "time_s": time.perf_counter() - t0,
        "gamma": r.gamma,
        "gamma_certified": r.gamma_certified,
        "rounds": r.iterations,
    }
    out["time_ratio_theorem2_over_comfort"] = out["theorem2"]["time_s"] / out["comfort"]["time_s"]
    return out


def _print_methods(m: dict) -> None:
    c, t = m["comfort"], m["theorem2"]
    print("End to end, as `can-hil design` runs it (same run, this machine):")
    print(
        f"  comfort (default)  {c['time_s']:8.2f} s  = design {c['design_s']:.2f} s + Wirtinger "
        f"certificate {c['certificate_s']:.2f} s (IPM): {c['scope']}, gamma = "
        + ("n/a" if c["gamma"] is None else f"{c['gamma']:.4f} {UNIT}")
    )
    if "comfort_certificate_clarabel" in m:
        k = m["comfort_certificate_clarabel"]
        print(
            f"  same certificate, CLARABEL {k['time_s']:8.2f} s: {k['scope']}, gamma = "
            + ("n/a" if k["gamma"] is None else f"{k['gamma']:.4f} {UNIT}")
        )
    print(
        f"  Theorem 2 (paper)  {t['time_s']:8.2f} s  ({t['rounds']} rounds, claimed gamma "
        f"{t['gamma']:.4f}, certified {t['gamma_certified']:.4f} {UNIT}, at the vertices)"
    )
    print(f"  time ratio Theorem 2 / comfort: {m['time_ratio_theorem2_over_comfort']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-methods", action="store_true", help="skip comfort vs Theorem 2")
    ap.add_argument(
        "--clarabel-cert", action="store_true", help="also run the certificate on CLARABEL"
    )
    ap.add_argument("--full", action="store_true", help="also time the whole synthesize()")
    ap.add_argument("--max-iter", type=int, default=1, help="convex-concave rounds for --full")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    res: dict = {"sdp": []}
    if not a.no_methods:
        res["methods"] = methods_once(a.clarabel_cert)
        if not a.json:
            _print_methods(res["methods"])
    for sv in ("CLARABEL", "SCS"):
        res["sdp"].append(sdp_once(sv))
        _progress(f"SDP {sv}: {res['sdp'][-1]['time_s']:.2f} s, gamma {res['sdp'][-1]['gamma']}")
    c, s = res["sdp"]
    res["sdp_time_ratio_scs_over_clarabel"] = s["time_s"] / c["time_s"]
    if a.full:
        res["full"] = [full_once(sv, a.max_iter) for sv in ("CLARABEL", "SCS")]
        res["full_time_ratio_scs_over_clarabel"] = (
            res["full"][1]["time_s"] / res["full"][0]["time_s"]
        )
    if a.json:
        print(json.dumps(res))
        return
    print("Theorem 2 SDP, paper example (round 1, 446 variables, LMIs 2 x 55x55):")
    for r in res["sdp"]:
        gam = "n/a" if r["gamma"] is None else f"{r['gamma']:.4f} {UNIT}"
        print(
            f"  {r['solver']:<9} {r['time_s']:8.2f} s  {r['iterations']:6d} it  "
            f"{r['solver_status']:<14} gamma = {gam}  "
            f"res prim {r['primal_residual']:.1e} dual {r['dual_residual']:.1e} (solver-reported)"
        )
    print(f"  time ratio SCS / CLARABEL: {res['sdp_time_ratio_scs_over_clarabel']:.1f}")
    if a.full:
        print(f"synthesize(max_iter={a.max_iter}), verified end to end:")
        for r in res["full"]:
            if r["ok"]:
                detail = (
                    f"{r['status']}, claimed gamma = {r['gamma']:.4f}, certified "
                    f"{r['gamma_certified']:.4f} {UNIT}"
                )
            else:
                detail = f"FAILED ({r['status']}): {r['error']}"
            print(f"  {r['solver']:<9} {r['time_s']:8.2f} s  {detail}")
        print(f"  time ratio SCS / CLARABEL: {res['full_time_ratio_scs_over_clarabel']:.1f}")


if __name__ == "__main__":
    main()
