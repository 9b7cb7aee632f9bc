"""The emulated full car on the CAN bus model: four corners' samples arbitrating on one bus.

`can-hil run` on scenarios/vehicle-bump-canbus.toml (the full-car bump, 500 kbit/s
with 40 % background, paper controller) in virtual time (`--clock virtual`: no host
stall moves a sample off the model) on udp_multicast inside a private namespace
(8 processes): the shaper queues each corner's SensorSample<c> on
the model at its own ID beside every frame it sees and the background, and delivers
it when the model ends its transmission.  Checked from the run folder; the offline
figures are recomputed here.  Plus a refusal before anything starts.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from can_hil.can import buslog
from can_hil.can import frames as fr
from can_hil.can.netns import list_netns
from can_hil.emulator import delivery, stallmon
from rt_verdict import ride_numbers

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "scenarios/vehicle-bump-canbus.toml")
ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.4"}
TAU_M, TAU_M_MAX, H = 0.010, 0.050, 0.020


def _rows(out: Path) -> list[dict]:
    with open(out / "shaper_delays.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def car_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fullcar-canbus")
    cmd = ["run", "--scenario", SCENARIO, "--controller", "paper", "--out", str(out), "--json"]
    cmd += ["--clock", "virtual"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_hil.cli", *cmd],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout, stderr = proc.communicate(timeout=900)  # the 7-DOF rig, lock-step, busy host
    assert proc.returncode == 0, stderr
    return out, json.loads(stdout), stderr, proc.pid


def test_the_analysis_is_reported_per_corner_before_the_run(car_run):
    _, s, err, _ = car_run
    lines = [ln for ln in err.splitlines() if "CAN bus model:" in ln]
    assert [ln.split("CAN bus model: ")[1].split(" ")[0] for ln in lines] == [
        f"SensorSample{c}" for c in fr.CORNERS
    ]
    assert err.index("CAN bus model:") < err.index("8 processes ready")
    an = s["shaper"]["delay_law"]["analyses"]
    w = [an[f"SensorSample{c}"]["worst_delay_s"] for c in fr.CORNERS]
    assert w == sorted(w) and w[-1] <= TAU_M_MAX - 0.001  # the shaper's 1 ms guard


def test_every_corner_delivered_in_bounds_on_the_model(car_run):
    out, s, _, _ = car_run
    sh = json.loads((out / "shaper.json").read_text())
    law = sh["delay_law"]
    assert law["law"] == "canbus" and sh["dropped"].get("tx_timeout", 0) == 0
    # in virtual time no host stalls a sample past tau_M (it would be dropped, not late)
    stale = sh["dropped"].get("stale_on_arrival", 0)
    assert stale == 0, sh["dropped"]
    # every frame seen on the real bus went onto the model: the corners' heartbeats and
    # actuator status at their own IDs, beside the background
    mf = law["modeled_frames"]
    assert mf["background"] > 1000
    for c in fr.CORNERS:
        assert mf[f"0x{fr.frame_id(fr.corner_name(fr.ACTUATOR_STATUS, c)):03X}"] > 400, mf
        assert mf[f"0x{fr.frame_id(fr.corner_name(fr.SENSOR_ALIVE, c)):03X}"] > 80, mf
    assert "0x080" not in mf and "0x0A0" not in mf  # no quarter-car data path
    assert law["modeled_bus_load"] == pytest.approx(0.46, abs=0.05)
    log = buslog.read(out / "bus.log")
    assert stallmon.load(out) is None
    rows = _rows(out)
    late_by_corner = law["queued_late_seqs_by_corner"]
    assert sum(len(v) for v in late_by_corner.values()) == 0, late_by_corner
    lost = 0
    for j, c in enumerate(fr.CORNERS):
        ch = delivery.delivery_check(log.corner(c), H, TAU_M, TAU_M_MAX)
        assert ch["released_frames"] > 5, (c, ch)
        assert ch["duplicated"] == 0 and ch["foreign"] == 0 and ch["in_order"], (c, ch)
        assert ch["delays_out_of_bounds"] == 0, (c, ch)
        lost += ch["lost"]
        assert s["bus_checks"][c] == ch
        # the model's delays (the host did not stall the sensor) inside the analysed bound
        a = law["analyses"][f"SensorSample{c}"]
        late = set(late_by_corner.get(c, []))
        mine = [r for r in rows if int(r["corner"]) == j and int(r["seq"]) not in late]
        tau = np.array([float(r["requested_delay_s"]) for r in mine])
        assert tau.size > 10
        assert np.all(tau >= a["best_delay_s"] - 1e-9) and np.all(tau <= a["worst_delay_s"] + 1e-9)
        # the summary's distribution: measured on the bus, in [tau_m, tau_M]
        m = s["network"]["corners"][c]["measured"]
        assert m["samples"] == ch["genuine_delivered"] and m["delays_out_of_bounds"] == 0
        assert TAU_M <= m["delay_min_s"] <= m["delay_median_s"] <= m["delay_p99_s"]
        assert m["delay_max_s"] <= TAU_M_MAX
    assert lost == stale


def test_a_lower_identifier_of_the_same_instant_goes_first(car_run):
    out, s, _, _ = car_run
    late = s["shaper"]["delay_law"]["queued_late_seqs_by_corner"]
    by_seq: dict[int, list[tuple[int, float]]] = {}
    for r in _rows(out):
        j, q = int(r["corner"]), int(r["seq"])
        if q not in set(late.get(fr.CORNERS[j], [])):
            by_seq.setdefault(q, []).append((j, float(r["requested_delay_s"])))
    together = [sorted(v) for v in by_seq.values() if len(v) > 1]
    assert len(together) > 10
    for xs in together:
        taus = [t for _, t in xs]
        assert all(b > a for a, b in zip(taus, taus[1:], strict=False)), xs


def test_heave_and_pitch_match_the_offline_full_car_on_the_model(car_run):
    """Within 2 % of the offline full car on the bus model and equal to its own replay
    (the run is in virtual time: its verdict holds on any host)."""
    out, s, _, _ = car_run
    ride_numbers(s, 0)  # the fixture asserted exit status 0
    rig = np.load(out / "rig.npz")
    from can_hil.control import controller
    from can_hil.model.scenario import load
    from can_hil.sim.metrics import rms
    from can_hil.sim.vehicle import simulate_vehicle

    sc = load(SCENARIO)
    off = simulate_vehicle(sc, controller.load("paper"))
    assert off.network is not None  # the offline run was on the bus model as well
    for j, key in ((0, "heave"), (1, "pitch")):
        emu, ref = rms(rig["acc"][:, j]), rms(off.acc[:, j])
        assert abs(emu / ref - 1) < 0.02, (key, emu, ref)
        assert s["rms_vs_offline_percent"][key] == pytest.approx(100 * (emu / ref - 1))
        # and its own replay, to rounding: virtual time leaves no timing difference
        assert abs(s["rms_vs_replay_percent"][key]) < 1e-7, s["rms_vs_replay_percent"]
    assert s["offline"]["network"]["corners"]["RR"]["delays_out_of_bounds"] == 0


def test_clean_shutdown(car_run):
    out, s, _, pid = car_run
    ns = s["bus"].rpartition("network namespace ")[2]
    assert ns.startswith("canhil-") and ns not in list_netns()
    assert not [p for p in Path("/dev/shm").glob(f"canhil-{pid}-*")]
    ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    assert [ln for ln in ps.splitlines() if str(out) in ln and "ps -eo" not in ln] == []


def test_an_overloaded_full_car_is_refused_before_anything_starts(tmp_path):
    p = tmp_path / "over.toml"
    # 47 ms base latency: the shaper's RR (base 47 + 1 ms guard + 2.21 ms) > 49 ms
    p.write_text(
        Path(SCENARIO).read_text().replace("# base_latency_s = 0.010", "base_latency_s = 0.047 #")
    )
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "can_hil.cli",
            "run",
            "--scenario",
            str(p),
            "--controller",
            "paper",
            "--out",
            str(out),
        ],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "SensorSampleRR (0x088)" in lines[0], r.stderr
    assert "exceeds tau_M 49 ms" in lines[0]
    assert not (out / "logs").exists()  # no process was started
