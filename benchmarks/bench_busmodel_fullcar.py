"""Per-corner sample delays of the full car on the CAN bus model: offline and from runs.

    python benchmarks/bench_busmodel_fullcar.py [--scenario S] [--instants N] [RUN_FOLDER ...]

Offline: N sampling instants (h apart) at which all four corners release a sample
(the time-triggered worst case of the traffic; an event-triggered run releases
fewer) through control/busdelay.VehicleBusDelay with the scenario's [network]
table (default scenarios/vehicle-bump-canbus.toml: 500 kbit/s, 40 % background),
per corner against its analysed worst case (can/rta.py, Davis et al. 2007) and
tau_M.  Each RUN_FOLDER (`can-hil run --vehicle full` with delay = "canbus") adds
per corner the shaper's modeled delays (shaper_delays.csv requested_delay_s,
samples queued late by a host stall left out) and the delays measured on the bus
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
from can_hil.control.busdelay import VehicleBusDelay
from can_hil.control.network import network_bounds
from can_hil.model.network import CanBusConfig
from can_hil.model.scenario import load
from can_hil.model.vehicle import CORNERS


def stats(name: str, d_s: np.ndarray, worst_s: float, tau_M: float) -> str:
    ms = d_s * 1e3
    return (
        f"{name:<36} n={ms.size:6d}  min {ms.min():7.3f}  median {np.median(ms):7.3f}  "
        f"p99 {np.percentile(ms, 99):7.3f}  max {ms.max():7.3f} ms; analysed worst "
        f"{worst_s * 1e3:.3f} ms, tau_M {tau_M * 1e3:g} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="scenarios/vehicle-bump-canbus.toml")
    ap.add_argument("--controller", default="paper")
    ap.add_argument("--instants", type=int, default=10_000)
    ap.add_argument("runs", nargs="*", type=Path)
    a = ap.parse_args()
    sc = load(a.scenario)
    ctrl = controller.load(a.controller)
    assert ctrl is not None
    h, tau_m, tau_M = network_bounds(sc, ctrl)
    t = time.perf_counter()
    law = VehicleBusDelay(sc.canbus or CanBusConfig(), h, tau_m, tau_M, seed=sc.seed)
    law.account_until = a.instants * h
    got: list[tuple[int, float, object, float]] = []
    for k in range(a.instants):
        for j in range(4):
            law.offer(j, k * h, k)
        got += law.advance((k + 1) * h + law.base - 1e-9)
    got += law.advance(a.instants * h + 1.0)
    wall = time.perf_counter() - t
    for line in law.lines():
        print(line)
    print(f"offline: {a.instants} instants x 4 corners in {wall:.2f} s, seed {sc.seed}")
    for j, c in enumerate(CORNERS):
        d = np.array([g[3] for g in got if g[0] == j])
        print(stats(f"  {c} offline, every instant", d, law.analyses[j].worst_delay_s, tau_M))
    bl = law.bus_load(a.instants * h)
    print(
        f"  offline bus load {bl['total_bus_load_percent']:.2f} %: "
        + ", ".join(f"{k} {v:.2f} %" for k, v in bl["bus_load_percent"].items())
    )
    for run in a.runs:
        sh = json.loads((run / "shaper.json").read_text())
        with open(run / "shaper_delays.csv") as f:
            rows = list(csv.DictReader(f))
        law_ = sh["delay_law"]
        late = law_.get("queued_late_seqs_by_corner", {})
        print(
            f"{run}: dropped {sh['dropped']}, modeled bus load "
            f"{100 * law_['modeled_bus_load']:.1f} %, queued late (host stalls) {late}"
        )
        for j, c in enumerate(CORNERS):
            mine = [r for r in rows if int(r["corner"]) == j]
            worst = law_["analyses"][f"SensorSample{c}"]["worst_delay_s"]
            skip = set(late.get(c, []))
            req = np.array(
                [float(r["requested_delay_s"]) for r in mine if int(r["seq"]) not in skip]
            )
            act = np.array([float(r["actual_delay_s"]) for r in mine])
            print(stats(f"  {c} emulated, modeled", req, worst, tau_M))
            print(stats(f"  {c} emulated, measured on the bus", act, worst, tau_M))


if __name__ == "__main__":
    main()
