"""Run time of one 10 s full-vehicle run (1 ms step, 10,000 RK4 steps, four corners).

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_vehicle.py [--repeat N]

CPU time of this process (time.process_time, so other load on the machine
counts less than in wall time) and wall time, best of --repeat, per case:
passive and `paper` on the bump on both tracks and on ISO 8608 class A at
40 km/h (the two-track random road costs its sum of 400 cosines per track,
computed once before the loop).  Each case runs both step paths of
simulate_vehicle: `numpy` (compiled=False: model/vehicle.py's numpy step and
DofcRuntime.step_blend, the earlier simulator's numbers bit for bit) and
`compiled` (model/vehicle_kernel.py and DofcRuntime.step, the default), in the
same process; the ratio is numpy CPU / compiled CPU, and x real time is the
scene's 10 s over the compiled CPU time.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from can_hil.control import controller as ctl
from can_hil.model import scenario as scn
from can_hil.sim.vehicle import simulate_vehicle

ROOT = Path(__file__).resolve().parents[1]
CASES = [
    ("bump both tracks", "scenarios/vehicle-bump-both.toml", "passive"),
    ("bump both tracks", "scenarios/vehicle-bump-both.toml", "paper"),
    ("ISO A 40 km/h", "scenarios/vehicle-random-class-a-40kmh.toml", "passive"),
    ("ISO A 40 km/h", "scenarios/vehicle-random-class-a-40kmh.toml", "paper"),
]


def best(sc, c, compiled: bool, repeat: int) -> tuple[float, float]:
    """(CPU s, wall s), each the best of `repeat` runs."""
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        simulate_vehicle(sc, c, compiled=compiled)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return min(cpu), min(wall)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per case and path, best counts")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(
        "| road | controller | numpy CPU s | compiled CPU s | numpy / compiled |"
        " compiled wall s | compiled x real time (CPU) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for road, path, spec in CASES:
        sc = scn.load(str(ROOT / path))
        c = ctl.load(spec)
        simulate_vehicle(sc, c, compiled=True)  # the kernels loaded (or compiled) first
        ref, _ = best(sc, c, False, a.repeat)
        cpu, wall = best(sc, c, True, a.repeat)
        print(
            f"| {road} | {spec} | {ref:.2f} | {cpu:.3f} | {ref / cpu:.1f}x | {wall:.3f} |"
            f" {sc.duration_s / cpu:.0f}x |",
            flush=True,
        )


if __name__ == "__main__":
    main()
