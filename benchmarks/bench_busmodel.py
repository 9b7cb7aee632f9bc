"""Sample delays on the CAN bus model: offline (CanBusDelay) and from a run folder.

    python benchmarks/bench_busmodel.py [--scenario S] [--samples N] [RUN_FOLDER ...]

Offline: N sporadic samples (h apart) through control/busdelay.CanBusDelay with the
scenario's [network] table (default scenarios/bump-canbus.toml: 500 kbit/s, 40 %
background), against the analysed worst case (can/rta.py, Davis et al. 2007).
Each RUN_FOLDER (`can-hil run` with delay = "canbus") adds the shaper's modeled
delays (shaper_delays.csv requested_delay_s) and the delays measured on the bus
(actual_delay_s), with the analysis the shaper ran (shaper.json).
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from can_hil.control import controller
from can_hil.control.busdelay import CanBusDelay
from can_hil.control.network import network_bounds
from can_hil.model.network import CanBusConfig
from can_hil.model.scenario import load


def stats(name: str, d_s: np.ndarray, worst_s: float, tau_M: float) -> str:
    ms = d_s * 1e3
    return (
        f"{name:<34} n={ms.size:6d}  min {ms.min():7.3f}  median {np.median(ms):7.3f}  "
        f"p99 {np.percentile(ms, 99):7.3f}  max {ms.max():7.3f} ms; analysed worst "
        f"{worst_s * 1e3:.3f} ms, tau_M {tau_M * 1e3:g} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="scenarios/bump-canbus.toml")
    ap.add_argument("--controller", default="comfort")
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("runs", nargs="*", type=Path)
    a = ap.parse_args()
    sc = load(a.scenario)
    ctrl = controller.load(a.controller)
    assert ctrl is not None
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    t = time.perf_counter()
    law = CanBusDelay(sc.canbus or CanBusConfig(), h, tau_m, tau_M, seed=sc.seed)
    d = np.array([law.delay_of(i * h) for i in range(a.samples)])
    wall = time.perf_counter() - t
    print(law.analysis.line())
    print(
        stats(f"offline ({a.samples} samples, {wall:.2f} s)", d, law.analysis.worst_delay_s, tau_M)
    )
    for run in a.runs:
        sh = json.loads((run / "shaper.json").read_text())
        with open(run / "shaper_delays.csv") as f:
            rows = list(csv.DictReader(f))
        worst = sh["delay_law"]["analysis"]["worst_delay_s"]
        req = np.array([float(r["requested_delay_s"]) for r in rows])
        act = np.array([float(r["actual_delay_s"]) for r in rows])
        print(
            f"{run}: dropped {sh['dropped']}, modeled bus load "
            f"{100 * sh['delay_law']['modeled_bus_load']:.1f} %"
        )
        print(stats("  emulated, modeled delay", req, worst, tau_M))
        print(stats("  emulated, measured on the bus", act, worst, tau_M))


if __name__ == "__main__":
    main()
