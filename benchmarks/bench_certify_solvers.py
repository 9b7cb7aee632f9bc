"""The certificate's two solvers on the same SDP, in the same run (docs/comfort.md 2.7).

    OMP_NUM_THREADS=1 python benchmarks/bench_certify_solvers.py

Cases: the rho-independent test DOFC (design/certify/examples.py example_skyhook, c = 1500 N s/m) on
rho in [0.9, 1] (affine loop: 2 Wirtinger LMIs 59 x 59 per eta point, 4 in all), and the
paper's eq. 51 controller with Jensen at its vertices (2 LMIs 35 x 35).  Prints wall time
(s), gamma ((m/s^2|m)/(m/s)) and scope for IPM (design/solver/lmisolve.py) and CLARABEL.
"""

from __future__ import annotations

import time

from can_hil.control.controller import load
from can_hil.design.certify.certificate import certify
from can_hil.design.certify.examples import example_skyhook, with_rho_bounds

CASES = [
    ("skyhook [0.9, 1], wirtinger", with_rho_bounds(example_skyhook(1500.0), 0.9), "wirtinger", 2),
    ("paper eq. 51, jensen, vertices", load("paper"), "jensen", 2),
]


def main() -> None:
    for label, ctrl, method, grid in CASES:
        t = {}
        for solver in ("IPM", "CLARABEL"):
            t0 = time.perf_counter()
            r = certify(ctrl, method=method, rho_grid=grid, solver=solver, refine=0)
            t[solver] = time.perf_counter() - t0
            g = "n/a" if r.gamma is None else f"{r.gamma:.4f}"
            print(f"{label:<34} {solver:<9} {t[solver]:7.2f} s  gamma {g}  {r.scope}", flush=True)
        print(f"{label:<34} time ratio CLARABEL / IPM: {t['CLARABEL'] / t['IPM']:.1f}")


if __name__ == "__main__":
    main()
