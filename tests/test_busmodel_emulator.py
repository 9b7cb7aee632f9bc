"""The emulator on the CAN bus model (delay = "canbus"): udp_multicast in a private namespace.

One bump run on the model (delays from the model, inside the analysed bound), one run
with a flood of top-priority frames (the data path starves on the modeled bus: samples
aborted, the actuator in its safe state with zero force, then back), one refusal.
The runs are in virtual time (`--clock virtual`): no host stall moves a sample off
the model, and each run equals the offline replay of its own network events.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess

import numpy as np
import pytest

from can_hil.can import buslog
from can_hil.emulator import delivery
from conftest import cli

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

# force the namespace path even on a host that has vcan0 (as tests/test_emulator.py)
ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.2"}
TAU_M, TAU_M_MAX, H = 0.010, 0.050, 0.020
VIRTUAL = ("--clock", "virtual")


def run_cli(*args: str, timeout: float = 400) -> subprocess.CompletedProcess:
    """conftest.cli on this module's bus (udp_multicast in a private namespace)."""
    return cli(*args, timeout=timeout, env=ENV)


CANBUS = '[network]\ndelay = "canbus"\nbitrate = 500000\nbackground_load = 0.4\n'


def _scenario(tmp_path, road: str, duration: float, net: str = CANBUS):
    p = tmp_path / "canbus.toml"
    p.write_text(f"name = 'canbus'\nduration_s = {duration}\nseed = 0\n{road}\n{net}")
    return p


def _rows(out):
    with open(out / "shaper_delays.csv") as f:
        return list(csv.DictReader(f))


def test_bump_on_the_bus_model_delivers_within_the_analysed_bound(tmp_path):
    sc = _scenario(tmp_path, "[road]\ntype = 'bump'\nspeed_kmh = 30.0", 10.0)
    out = tmp_path / "run"
    p = run_cli("run", "--scenario", str(sc), "--out", str(out), "--quiet", "--json", *VIRTUAL)
    assert p.returncode == 0, p.stderr
    sh = json.loads((out / "shaper.json").read_text())
    law = sh["delay_law"]
    assert law["law"] == "canbus" and sh["dropped"].get("tx_timeout", 0) == 0
    # in virtual time no host stalls a sample past tau_M (it would be dropped, not late)
    stale = sh["dropped"].get("stale_on_arrival", 0)
    assert stale == 0, sh["dropped"]
    a = law["analysis"]
    assert a["worst_delay_s"] <= TAU_M_MAX
    # every frame seen on the real bus went onto the model, besides the background
    assert law["modeled_frames"]["background"] > 1000 and law["modeled_frames"]["0x0A0"] > 400
    assert law["modeled_bus_load"] == pytest.approx(0.4, abs=0.05)
    late = set(law["queued_late_seqs"])  # the host stalled the sensor: outside the model
    assert late == set(), late
    modeled = np.array(
        [float(r["requested_delay_s"]) for r in _rows(out) if int(r["seq"]) not in late]
    )
    assert modeled.size > 10
    assert np.all(modeled >= a["best_delay_s"] - 1e-9)
    assert np.all(modeled <= a["worst_delay_s"] + 1e-9)
    log = buslog.read(out / "bus.log")
    c = delivery.delivery_check(log, H, TAU_M, TAU_M_MAX)
    assert c["lost"] == 0 and c["in_order"] and c["delays_out_of_bounds"] == 0, c
    _equals_its_replay(out, json.loads(p.stdout))


def _equals_its_replay(out, s: dict) -> None:
    rig = np.load(out / "rig.npz")
    rms = float(np.sqrt(np.mean(rig["accel"] ** 2)))
    assert s["clock"] == "virtual" and s["replay"] is not None
    assert rms == pytest.approx(s["replay"]["rms_accel_mps2"], rel=1e-9, abs=0.0), s["replay"]


def test_a_flood_starves_the_data_path_safe_state_then_recovery(tmp_path):
    # class-C road at 60 km/h: the trigger releases most samples, so the loss shows at once
    road = "[road]\ntype = 'iso8608'\nroad_class = 'C'\nspeed_kmh = 60.0"
    sc = _scenario(tmp_path, road, 8.0)
    out = tmp_path / "run"
    p = run_cli(
        "run",
        "--scenario",
        str(sc),
        "--inject",
        "flood@2:4",
        "--out",
        str(out),
        "--quiet",
        "--json",
        *VIRTUAL,
    )
    assert p.returncode == 0, p.stderr
    sh = json.loads((out / "shaper.json").read_text())
    assert sh["delay_law"]["modeled_frames"]["0x000"] > 1000  # the flood, on the model
    assert sh["dropped"].get("tx_timeout", 0) > 30  # samples aborted, not delivered stale
    rows = _rows(out)
    during = [r for r in rows if 2.1 < float(r["sample_time_s"]) < 3.9]
    assert during == []  # nothing gets through the flood
    assert any(float(r["sample_time_s"]) > 4.5 for r in rows)  # and samples flow again
    a = json.loads((out / "actuator.json").read_text())
    ev = a["events"]
    assert [e[1] for e in ev] == ["enter_safe", "exit_safe"], ev
    assert 2.0 < ev[0][0] < 2.6 and 4.0 < ev[1][0] < 5.5, ev
    assert a["alives_with_sample_overdue"] > 0
    acc = np.load(out / "actuator.npz")
    mode, u = acc["mode"], acc["u"]
    assert mode.sum() > 1000 and np.all(u[mode == 1] == 0.0)  # safe: zero force
    k_back = int(ev[1][0] * 1000)
    assert np.all(mode[k_back + 5 :] == 0) and np.any(u[k_back + 5 :] != 0.0)
    # what was delivered stayed within the bounds (late ones were aborted instead)
    log = buslog.read(out / "bus.log")
    c = delivery.delivery_check(log, H, TAU_M, TAU_M_MAX)
    assert c["lost"] == sh["dropped"]["tx_timeout"] and "stale_on_arrival" not in sh["dropped"]
    assert c["in_order"]
    assert c["delays_out_of_bounds"] == 0, c
    # the safe state, the aborted samples and the recovery, replayed offline: the same
    _equals_its_replay(out, json.loads(p.stdout))


def test_a_run_whose_worst_case_exceeds_tau_M_is_refused_before_it_starts(tmp_path):
    net = CANBUS + "base_latency_s = 0.0485\n"
    sc = _scenario(tmp_path, "[road]\ntype = 'bump'", 2.0, net)
    out = tmp_path / "run"
    p = run_cli("run", "--scenario", str(sc), "--out", str(out), "--quiet", timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "exceeds tau_M" in lines[0], p.stderr
    assert not (out / "logs").exists()  # no process was started
