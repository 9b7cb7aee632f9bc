"""A campaign's rows summarized per controller, printed, and plotted."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

#: (column, unit, printed scale, printed unit) of the summarized metrics
METRICS = (
    ("rms_accel_mps2", "m/s^2", 1.0, "m/s^2"),
    ("aw_rms_mps2", "m/s^2", 1.0, "m/s^2"),
    ("mtvv_mps2", "m/s^2", 1.0, "m/s^2"),
    ("vdv_mps175", "m/s^1.75", 1.0, "m/s^1.75"),
    ("peak_accel_mps2", "m/s^2", 1.0, "m/s^2"),
    ("max_suspension_deflection_m", "m", 1e3, "mm"),
    ("max_normalized_tyre_load", "1", 1.0, "1"),
    ("max_actuator_force_n", "N", 1.0, "N"),
    ("transmitted", "packets", 1.0, "packets"),
)
INPUTS = ("run_id", "road", "speed_kmh", "fault", "delay", "tau_m_s", "tau_M_s", "seed")
WORST_BY = "rms_accel_mps2"


def summarize(table: Any, spec_source: str, seed: int) -> dict[str, Any]:
    """Per controller: runs, median, p95 and worst (max) of each metric, and the worst run's
    inputs (the run with the largest RMS body acceleration)."""
    cols = table.to_pydict()
    ctrl = np.array(cols["controller"], dtype=object)
    out: dict[str, Any] = {"sweep": spec_source, "seed": seed, "runs": len(ctrl), "controllers": {}}
    for name in dict.fromkeys(cols["controller"]):
        sel = np.flatnonzero(ctrl == name)
        d: dict[str, Any] = {"runs": int(sel.size)}
        for key, unit, _, _ in METRICS:
            v = np.asarray(cols[key], dtype=float)[sel]
            d[key] = {
                "unit": unit,
                "median": float(np.median(v)),
                "p95": float(np.percentile(v, 95)),
                "worst": float(np.max(v)),
            }
        w = int(sel[np.argmax(np.asarray(cols[WORST_BY], dtype=float)[sel])])
        d["worst_run"] = {k: cols[k][w] for k in INPUTS}
        d["worst_run"]["by"] = WORST_BY
        out["controllers"][name] = d
    return out


def format_table(s: dict[str, Any]) -> str:
    """The printed table: one line per controller and metric."""
    lines = [
        f"sweep {s['sweep']} (seed {s['seed']}): {s['runs']} runs; "
        "median / p95 / worst over the runs of each controller"
    ]
    head = f"{'controller':<28} {'metric':<30} {'median':>10} {'p95':>10} {'worst':>10}  unit"
    lines += [head, "-" * len(head)]
    for name, d in s["controllers"].items():
        label = Path(name).name[:28]  # a controller file by its file name
        for key, _, scale, unit in METRICS:
            m = d[key]
            vals = " ".join(f"{scale * m[q]:>10.4g}" for q in ("median", "p95", "worst"))
            lines.append(f"{label:<28} {key:<30} {vals}  {unit}")
        w = d["worst_run"]
        lines.append(
            f"{'':<28} worst RMS: run {w['run_id']}, {w['road']}, fault {w['fault']}, "
            f"delay {w['delay']} [{w['tau_m_s']}, {w['tau_M_s']}] s, seed {w['seed']}"
        )
    return "\n".join(lines)


def write_summary(s: dict[str, Any], out: Path) -> Path:
    p = out / "summary.json"
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(s, indent=2) + "\n")
    os.replace(tmp, p)
    return p


def plot(table: Any, s: dict[str, Any], spec: Any, out: Path) -> list[Path]:
    """RMS and packet-count histograms per controller; each worst case re-simulated from its
    seed with the single-run simulator (body acceleration and deflection over time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from can_hil.sim.simulate import simulate
    from can_hil.sweep.spec import load_controllers

    cols = table.to_pydict()
    ctrl = np.array(cols["controller"], dtype=object)
    names = list(s["controllers"])
    foot = f"source: {s['sweep']}, seed {s['seed']}, {s['runs']} runs"
    paths = []
    for key, label, fname in (
        ("rms_accel_mps2", "RMS body acceleration (m/s^2)", "rms_accel.png"),
        ("transmitted", "packets transmitted per run", "packets.png"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4))
        for name in names:
            v = np.asarray(cols[key], dtype=float)[ctrl == name]
            if key == "transmitted" and not v.any():
                continue  # passive: no network
            ax.hist(v, bins=40, alpha=0.55, label=f"{name} ({v.size} runs)")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
        fig.text(0.01, 0.01, foot, fontsize=7)
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        paths.append(out / fname)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    ctrls = load_controllers(spec)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for name in names:
        rid = s["controllers"][name]["worst_run"]["run_id"]
        sc = spec.scenario(spec.run_inputs(rid))
        r = simulate(sc, ctrls[name])
        a1.plot(r.t, r.accel, lw=0.8, label=f"{name}: run {rid}, {sc.road.describe()}")
        a2.plot(r.t, 1e3 * r.deflection, lw=0.8)
    a1.set_ylabel("body accel (m/s^2)")
    a2.set_ylabel("deflection (mm)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=7)
    a1.set_title("worst case per controller (largest RMS), re-simulated from its seed")
    fig.text(0.01, 0.01, foot, fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    paths.append(out / "worst_case.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
