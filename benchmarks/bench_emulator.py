"""Emulator timing: actuator step jitter, shaper delay error, bus latency, shaper saturation.

1. A full bump run (`can-hil run`, scenario bump, seed 0, controller paper) on the
   default bus: actuator ECU step lateness (median, p99, worst) and deadline misses,
   the shaper's delay error (actual - requested, p99) and the delivered delays.
2. Shaper saturation: a blaster sends SensorSample frames at --rate frames/s (4000 =
   a saturated 500 kbit/s bus of 8-byte frames) for --seconds; the shaper (time base:
   reception) delays each into [10, 50] ms; a receiver dates both copies of every frame
   on its own socket clock.  Reported: frames lost, delays out of bounds, p99 error.
   Baseline in the same run: the bus's own transport latency (benchmarks/
   bench_bus_latency.py method), against which the shaper's error is a ratio.

    python benchmarks/bench_emulator.py [--rate 4000] [--seconds 3] [--skip-run]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from can_hil.can import frames as fr
from can_hil.can import sequence
from can_hil.can.bus import default_bus_config, open_bus
from can_hil.can.netns import PrivateNetns


def _blast(rate: float, seconds: float) -> None:
    n = int(rate * seconds)
    counter = sequence.AliveCounter()
    with open_bus() as bus:
        print("READY", flush=True)
        time.sleep(1.0)
        t0 = time.monotonic()
        for i in range(n):  # paced in 1 ms bursts so the blaster leaves CPU to the rest
            due = t0 + i / rate
            if due > time.monotonic():
                time.sleep(max(0.0, due - time.monotonic()))
            bus.send(fr.encode_sensor_sample(i, 0.1, 0.001, counter.next()))


def _receive(n: int, seconds: float) -> None:
    rel: dict[int, float] = {}
    dl: dict[int, float] = {}
    last_r = last_d = None
    with open_bus() as bus:
        import socket

        inner = getattr(bus, "inner", bus)  # measurement tool: room for bursts
        sock = getattr(getattr(inner, "_multicast", None), "_socket", None)
        if sock is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        print("READY", flush=True)
        end = time.monotonic() + seconds + 8
        while time.monotonic() < end and len(dl) < n:
            m = bus.recv(0.5)
            if m is None:
                continue
            d = fr.decode(m)
            if d.name == fr.SENSOR_SAMPLE:
                last_r = sequence.unwrap_seq(int(d["Seq"]), last_r)
                rel[last_r] = m.timestamp
            elif d.name == fr.SENSOR_SAMPLE_DELIVERED:
                last_d = sequence.unwrap_seq(int(d["Seq"]), last_d)
                dl[last_d] = m.timestamp
    delays = [dl[s] - rel[s] for s in dl if s in rel]
    print(json.dumps({"released_seen": len(rel), "delivered": len(dl), "delays": delays}))


def saturation(rate: float, seconds: float) -> dict:
    n = int(rate * seconds)
    cfg = default_bus_config()
    env = {**os.environ, **cfg.env()}
    me = [sys.executable, __file__]
    out = Path(tempfile.mkdtemp(prefix="canhil-bench-"))
    ns = PrivateNetns(name=cfg.netns) if cfg.create_netns else None
    wrap = (lambda c: ns.wrap(c)) if ns else (lambda c: c)
    try:
        if ns:
            ns.create()
        shaper = subprocess.Popen(
            wrap(
                [
                    sys.executable,
                    "-m",
                    "can_hil.cli",
                    "ecu",
                    "shaper",
                    "--time-base",
                    "rx",
                    "--duration",
                    str(seconds + 2),
                    "--out",
                    str(out),
                ]
            ),
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        recv = subprocess.Popen(
            wrap(me + ["--role", "recv", "--n", str(n), "--seconds", str(seconds)]),
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        for p in (shaper, recv):
            assert p.stdout.readline().startswith("READY")
        blast = subprocess.Popen(
            wrap(me + ["--role", "blast", "--rate", str(rate), "--seconds", str(seconds)]),
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        res = json.loads(recv.communicate(timeout=seconds + 30)[0].strip().splitlines()[-1])
        blast.wait(timeout=30)
        shaper.wait(timeout=seconds + 30)
    finally:
        if ns:
            ns.delete()
    rows = list(csv.DictReader(open(out / "shaper_delays.csv")))
    req = np.array([float(r["requested_delay_s"]) for r in rows])
    act = np.array([float(r["actual_delay_s"]) for r in rows])
    sched = np.array([float(r["scheduled_delay_s"]) for r in rows])
    d = np.array(res["delays"])
    return {
        "rate_frames_per_s": rate,
        "sent": n,
        "delivered": res["delivered"],
        "lost": n - res["delivered"],
        "delays_out_of_bounds": int(np.sum((d < 0.010) | (d > 0.050))),
        "delay_min_ms": float(d.min() * 1e3),
        "delay_max_ms": float(d.max() * 1e3),
        "shaper_error_p99_ms": float(np.percentile(act - sched, 99) * 1e3),
        "shaper_error_max_ms": float((act - sched).max() * 1e3),
        "ordering_wait_median_ms": float(np.median(sched - req) * 1e3),
    }


def full_run() -> dict:
    out = Path(tempfile.mkdtemp(prefix="canhil-bench-run-"))
    p = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", "run", "--out", str(out), "--quiet", "--json"],
        capture_output=True,
        text=True,
    )
    if p.returncode not in (0, 3):  # 3: the run ended, but not in real time
        raise SystemExit(p.stderr)
    s = json.loads(p.stdout)
    rows = list(csv.DictReader(open(out / "shaper_delays.csv")))
    err = np.array([float(r["actual_delay_s"]) - float(r["scheduled_delay_s"]) for r in rows])
    return {
        "actuator": s["actuator"]["timing"],
        "rig": s["rig"]["timing"],
        "shaper_error_p99_ms": float(np.percentile(err, 99) * 1e3),
        "delivered_delay_ms": (
            s["bus_checks"]["delay_min_s"] * 1e3,
            s["bus_checks"]["delay_max_s"] * 1e3,
        ),
        # a run outside its real-time budget has no valid ride numbers
        "rms_vs_offline_percent": s.get("rms_vs_offline_percent"),
        "realtime": s["realtime"],
        "bus": s["bus"],
    }


def bus_latency() -> dict:
    p = subprocess.run(
        [
            sys.executable,
            str(Path(__file__).with_name("bench_bus_latency.py")),
            "--n",
            "1000",
            "--json",
        ],
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        return {"error": p.stderr.strip()[-300:]}
    return json.loads(p.stdout)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role")
    ap.add_argument("--rate", type=float, default=4000.0)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--n", type=int, default=0)
    ap.add_argument("--skip-run", action="store_true")
    a = ap.parse_args()
    if a.role == "blast":
        return _blast(a.rate, a.seconds)
    if a.role == "recv":
        return _receive(a.n, a.seconds)
    lat = bus_latency()
    if "one_way_app" in lat:
        o = lat["one_way_app"]
        print(
            f"bus transport latency on {lat['bus']} (send -> receiver's recv returns, "
            f"{o['n']} frames): median {o['median_ms']:.3f} ms, p99 {o['p99_ms']:.3f} ms, "
            f"worst {o['max_ms']:.3f} ms"
        )
    else:
        print("bus transport latency: not measured:", lat.get("error"))
    if not a.skip_run:
        r = full_run()
        t = r["actuator"]
        print(f"full bump run on {r['bus']}:")
        print(
            f"  actuator step lateness: median {t['jitter_median_ms']:.3f} ms, p99 "
            f"{t['jitter_p99_ms']:.3f} ms, worst {t['jitter_max_ms']:.3f} ms; "
            f"{t['deadline_misses']} of {t['steps']} steps later than {t['deadline_s'] * 1e3:g} ms"
        )
        rt = r["rig"]
        print(
            f"  rig step lateness: p99 {rt['jitter_p99_ms']:.3f} ms, worst "
            f"{rt['jitter_max_ms']:.3f} ms, {rt['deadline_misses']} misses"
        )
        print(
            f"  shaper delay error (actual - scheduled) p99 {r['shaper_error_p99_ms']:.3f} ms; "
            f"delivered delays {r['delivered_delay_ms'][0]:.2f} .. "
            f"{r['delivered_delay_ms'][1]:.2f} ms (bounds 10 .. 50 ms)"
        )
        v = r["realtime"]
        print(f"  verdict: {v['verdict']}" + "".join(f"\n    - {x}" for x in v["reasons"]))
        if v["kept"]:
            print(f"  RMS body acceleration vs offline: {r['rms_vs_offline_percent']:+.2f} %")
        else:
            print("  RMS body acceleration vs offline: not valid (not in real time)")
    s = saturation(a.rate, a.seconds)
    print(
        f"shaper saturation at {s['rate_frames_per_s']:.0f} frames/s for {a.seconds:g} s: "
        f"{s['delivered']} of {s['sent']} delivered ({s['lost']} lost), "
        f"{s['delays_out_of_bounds']} delays out of [10, 50] ms "
        f"(min {s['delay_min_ms']:.2f}, max {s['delay_max_ms']:.2f} ms); shaper error p99 "
        f"{s['shaper_error_p99_ms']:.3f} ms, worst {s['shaper_error_max_ms']:.3f} ms "
        f"(actual - scheduled; keeping order adds a median {s['ordering_wait_median_ms']:.1f} ms "
        "to the requested delay at this rate)"
    )
    base = lat.get("one_way_app", {}).get("p99_ms")
    if base:
        print(f"  ratio shaper error p99 / bus latency p99: {s['shaper_error_p99_ms'] / base:.2f}")


if __name__ == "__main__":
    main()
