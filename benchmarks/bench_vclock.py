"""Virtual time against real time: the same `can-hil run`, wall time and results.

Runs one scenario (default: bump, controller paper, seed 0, 10 s) with
`--clock real-time` and with `--clock virtual`, in this order, on the default bus
(udp_multicast in a private namespace when there is no vcan0), and prints for
each: the wall time of the whole command (s, this script's monotonic clock), of
the run itself (virtual: the clock master's record; real time: scene time), the
RMS body acceleration (m/s^2, summary.json) and its difference to the run's own
offline replay (%, summary.json rms_vs_replay_percent); then the ratio of the
virtual run's wall time to the real-time run's, both measured here.

    python benchmarks/bench_vclock.py [--scenario bump] [--vehicle full] [--taskset 0]

--taskset CPU pins both runs (and their children) to that CPU, as a slow host.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(clock: str, a: argparse.Namespace, out: Path) -> tuple[float, dict, str]:
    cmd = [sys.executable, "-m", "can_hil.cli", "run", "--scenario", a.scenario]
    cmd += ["--controller", a.controller, "--clock", clock, "--out", str(out), "--json"]
    if a.vehicle:
        cmd += ["--vehicle", a.vehicle]
    if a.taskset is not None:
        cmd = ["taskset", "-c", str(a.taskset), *cmd]
    t = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    wall = time.monotonic() - t
    if p.returncode != 0:
        sys.exit(f"bench_vclock: the {clock} run failed:\n{p.stderr[-2000:]}")
    line = next((ln for ln in p.stderr.splitlines() if "virtual time" in ln and "turns" in ln), "")
    return wall, json.loads(p.stdout), line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="bump")
    ap.add_argument("--controller", default="paper")
    ap.add_argument("--vehicle", choices=("quarter", "full"))
    ap.add_argument("--taskset", type=int, help="pin both runs to this CPU")
    a = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory(prefix="bench-vclock-") as tmp:
        for clock in ("real-time", "virtual"):
            wall, s, line = _run(clock, a, Path(tmp) / clock)
            res[clock] = wall
            rms = s.get("rms_accel_mps2", s.get("heave_rms_mps2"))
            rp = s.get("rms_vs_replay_percent")
            rp_txt = (
                f"{rp:+.2e} %"
                if isinstance(rp, float)
                else ", ".join(f"{k} {v:+.2e} %" for k, v in (rp or {}).items())
            )
            print(
                f"{clock:>9}: whole command {wall:6.1f} s wall; RMS body accel {rms:.6f} m/s^2 "
                f"(summary.json), vs its replay {rp_txt}"
            )
            if line:
                print(f"           {line.split('can-hil run: ')[-1]}")
    pin = f", pinned to CPU {a.taskset}" if a.taskset is not None else ""
    print(
        f"virtual / real-time wall time: {res['virtual'] / res['real-time']:.2f} "
        f"(both measured in this run{pin}; scenario {a.scenario}, controller {a.controller})"
    )


if __name__ == "__main__":
    main()
