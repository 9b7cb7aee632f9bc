"""`can-hil sweep` speed and memory against a loop of the single-run simulator.

The campaign: N runs of the 10 s bump (eq. 52, 30 km/h, 1 ms step), the
`paper` controller and fault profile, uniform delays in [10, 50] ms, each run
with its own seed (SeedSequence(2026, spawn_key=(run,))), in batches of
1000 runs (fewer when N is small, so that every worker gets two: 250 for
N = 1000) on the embedded LocalCluster (one single-threaded worker per CPU, on
127.0.0.1).  The wall time includes starting the cluster and writing the
Parquet rows.  The baseline is sim.simulate called in a loop on the same
runs, measured on a sample (--sample runs, one core) and extrapolated to N:
the script says so when it prints.  Each N runs in a fresh process, so the
peak RSS printed (driver and largest worker, from getrusage) is that
campaign's own.  CPU times are printed beside the wall times: the 2 CPUs
here are shared with other jobs, and the wall time is only as good as the
CPU the campaign gets.

Measured (2 CPUs, 2026-12-16): 10,000 runs in 4.38, 6.90, 8.16 and 8.34 s wall
(cluster start 0.67-1.12 s) at a 1-min load average of 2.8-4.0 (other jobs on
the same CPUs), 4.75-5.61 s at 0.8-1.5 on an earlier version; the workers' CPU
0.71-0.79 ms/run in all, start-up included (the version before the batched
network bookkeeping: 13.3 s quiet, 12.2 s at 1.6, 2.2 ms/run). 1,000 runs
1.94-3.12 s. Single-run loop 27.6 ms/run: 30.8x wall, 34.7x CPU. Peak RSS
driver 157 / 169 / 154 MiB, largest worker 103 / 108 / 114 MiB at 1,000 /
10,000 / 20,000 runs (10,000 includes the single-run sample in the driver).

    python benchmarks/bench_sweep.py [--runs 1000 10000] [--sample 200]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = """
[sweep]
name = "bench"
seed = 2026
repetitions = {n}
duration_s = 10.0
step_s = 0.001
batch_size = {batch}
[grid]
controllers = ["paper"]
roads = [{{ type = "bump" }}]
speeds_kmh = [30.0]
faults = ["paper"]
delays = [{{ law = "uniform" }}]
"""


def batch_size(n: int) -> int:
    """Runs per Dask task: 1000 (per-step work amortized over more loops: 0.58 ms/run
    against 0.75 at 500 on one core), fewer when that would leave a worker idle."""
    return max(100, min(1000, n // (2 * (os.cpu_count() or 1))))


def maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def one(n: int, sample: int) -> dict:
    from can_hil.sweep import campaign
    from can_hil.sweep.spec import load

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "bench.toml"
        p.write_text(SPEC.format(n=n, batch=batch_size(n)))
        spec = load(str(p))
        res: dict = {"runs": n, "cpus": os.cpu_count()}
        if sample:
            from can_hil.sim.simulate import simulate
            from can_hil.sweep.spec import load_controllers

            c = load_controllers(spec)["paper"]
            scs = [spec.scenario(spec.run_inputs(r)) for r in range(sample)]
            t0, c0 = time.perf_counter(), time.process_time()
            for sc in scs:
                simulate(sc, c)
            res["single_s_per_run"] = (time.perf_counter() - t0) / sample
            res["single_cpu_s_per_run"] = (time.process_time() - c0) / sample
            res["sample"] = sample
        t0, c0 = time.perf_counter(), time.process_time()
        with campaign.dask_client() as client:
            t_start = time.perf_counter() - t0
            out = campaign.run(spec, Path(tmp) / "out", client, progress=False)
            workers = client.run(maxrss_mib)
            cpu = client.run(time.process_time)  # each worker's CPU time since it started
        res["wall_s"] = time.perf_counter() - t0
        res["driver_cpu_s"] = time.process_time() - c0  # the scheduler runs in the driver
        res["batch_size"] = spec.batch_size
        res["tasks"] = len(spec.batches())
        res["cluster_start_s"] = t_start
        assert out.done == n and len(campaign.read_rows(Path(tmp) / "out")) == n
        res["driver_rss_mib"] = maxrss_mib()
        res["worker_rss_mib"] = max(workers.values())
        res["workers"] = len(workers)
        res["worker_cpu_s"] = sum(cpu.values())
        res["load_avg"] = os.getloadavg()[0]
        return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--sample", type=int, default=200, help="single-run loop sample (runs)")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one(a.one, a.sample)))
        return
    print(
        f"bench_sweep: 10 s bump runs, paper controller, uniform delays, {os.cpu_count()} CPUs "
        f"(shared with other jobs: timings are noisy)"
    )
    for n in a.runs:
        cmd = [sys.executable, __file__, "--one", str(n), "--sample", str(a.sample)]
        # one BLAS thread in the driver too (Dask's workers have one by default): the
        # single-run loop's 4x4 products only lose to thread hand-offs on 2 shared CPUs
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
        r = json.loads(out)
        rate = n / r["wall_s"]
        line = (
            f"  {n:>6} runs: sweep {r['wall_s']:.2f} s wall incl. LocalCluster start "
            f"{r['cluster_start_s']:.2f} s ({r['workers']} workers), {rate:.0f} runs/s; "
            f"peak RSS driver {r['driver_rss_mib']:.0f} MiB, largest worker "
            f"{r['worker_rss_mib']:.0f} MiB"
        )
        print(line)
        print(
            f"          {r['tasks']} tasks of {r['batch_size']} runs; worker CPU "
            f"{r['worker_cpu_s']:.1f} s in all ({1e3 * r['worker_cpu_s'] / n:.2f} ms/run incl. "
            f"worker start-up), driver CPU {r['driver_cpu_s']:.1f} s; 1-min load average "
            f"at the end {r['load_avg']:.1f}"
        )
        if "single_s_per_run" in r:
            loop = r["single_s_per_run"] * n
            cpu = r["single_cpu_s_per_run"] * n
            print(
                f"          single-run loop: {1e3 * r['single_s_per_run']:.1f} ms/run wall, "
                f"{1e3 * r['single_cpu_s_per_run']:.1f} ms/run CPU, measured on {r['sample']} "
                f"runs and extrapolated to {n}: {loop:.1f} s wall, {cpu:.1f} s CPU; "
                f"ratio {loop / r['wall_s']:.1f}x wall, {cpu / r['worker_cpu_s']:.1f}x CPU"
            )


if __name__ == "__main__":
    main()
