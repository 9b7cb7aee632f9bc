"""The emulated full car: four corners on one bus, against the offline full-car simulator.

`can-hil run` on scenarios/vehicle-bump-both.toml (10 s, paper controller, chen-guo
car, the paper's fault at every corner) in virtual time (`--clock virtual`: the
same processes on the same bus, time in lock-step, so the results do not depend
on the host's load) on udp_multicast inside a private namespace: the rig on the
7-DOF plant, a sensor ECU per corner, one actuator ECU running the four loops, the
shaper and the bench (8 processes; the stall monitor is for real time only).
Checked from what a user gets: the candump log, rig.npz, the JSON files; and
against the offline replay of the run's own network events, to rounding.
"""

from __future__ import annotations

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
from conftest import cli, shm_blocks
from rt_verdict import check_exit, ride_numbers

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "scenarios/vehicle-bump-both.toml")
ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.3"}
TAU_M, TAU_M_MAX, H = 0.010, 0.050, 0.020
VIRTUAL = ["--clock", "virtual"]
RUN_TIMEOUT_S = 900  # the 7-DOF rig in Python, lock-step, on a busy 2-CPU machine


def run_cli(
    *args: str, timeout: float = 180, env: dict | None = None
) -> subprocess.CompletedProcess:
    """conftest.cli on this module's bus (udp_multicast in a private namespace)."""
    return cli(*args, timeout=timeout, env={**ENV, **(env or {})})


def own_procs(out: Path) -> list[str]:
    """Processes still running with this run's folder on their command line."""
    p = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True)
    return [ln for ln in p.stdout.splitlines() if str(out) in ln and "ps -eo" not in ln]


def late_ones_reached_the_shaper_late(out: Path, log, c: str) -> int:
    """How many of corner c's deliveries later than tau_M were samples that reached the
    shaper after their due time (shaper_delays.csv: scheduled delay > requested, sent on
    arrival): the sending sensor ECU was starved of CPU, not the shaper late.  The
    stall monitor explains the shaper's own late sends (delivery_check)."""
    rows = np.loadtxt(out / "shaper_delays.csv", delimiter=",", skiprows=1, ndmin=2)
    rows = rows[rows[:, 5] == fr.CORNERS.index(c)]
    by_seq = {int(r[0]): r for r in rows}
    late = [q for t, q, _ in log.corner_delivered[c] if t - (log.t0 + q * H) > TAU_M_MAX]
    return sum(1 for q in late if by_seq[q][4] > by_seq[q][2] + 1e-6)


@pytest.fixture(scope="module")
def car_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fullcar")
    cmd = ["run", "--scenario", SCENARIO, "--controller", "paper", "--out", str(out), "--json"]
    cmd += VIRTUAL
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_hil.cli", *cmd],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    p = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    assert p.returncode in (0, 3), p.stderr
    s = json.loads(p.stdout)
    check_exit(p.returncode, s)
    return out, s, p, proc.pid


def test_every_corner_delivered_once_in_order_in_bounds(car_run):
    out, s, p, _ = car_run
    assert "8 processes ready" in p.stderr  # 4 sensors, actuator, rig, shaper, bench
    assert s["clock"] == "virtual"
    log = buslog.read(out / "bus.log")  # the candump log alone
    assert stallmon.load(out) is None  # no host stalls to witness in virtual time
    assert log.errors == {}
    for c in fr.CORNERS:
        cl = log.corner(c)
        ch = delivery.delivery_check(cl, H, TAU_M, TAU_M_MAX)
        assert ch["released_frames"] > 5, (c, ch)  # every corner's trigger released samples
        assert ch["lost"] == 0 and ch["duplicated"] == 0 and ch["foreign"] == 0, (c, ch)
        assert ch["in_order"] and ch["same_sequence"], (c, ch)
        # in virtual time no sensor ECU is starved: every delay within the bounds
        assert ch["delays_out_of_bounds"] == 0 and TAU_M <= ch["delay_min_s"], (c, ch)
        assert (
            ch["delay_max_s"] <= TAU_M_MAX and late_ones_reached_the_shaper_late(out, log, c) == 0
        )
        assert s["bus_checks"][c] == ch
        assert s["samples_due_not_reached"][c] == [], c
        a = json.loads((out / f"actuator-{c}.json").read_text())
        assert a["rejected"] == {} and a["events"] == [] and a["missing_history"] == 0, a
        assert a["loops_in_process"] == 4 and a["unknown_ids"] == {}
    # the quarter car's data path stayed silent
    assert log.released == [] and log.delivered == []


def test_each_corner_released_by_its_own_sensor_only(car_run):
    out, s, _, _ = car_run
    log = buslog.read(out / "bus.log")
    seen = set()
    for c in fr.CORNERS:
        files = list(out.glob(f"sensor-{c}-*.json"))
        assert len(files) == 1, c
        sj = json.loads(files[0].read_text())
        assert sj["corner"] == c and sj["sampled"] == 500
        on_bus = [q for _, q, _ in log.corner_released[c]]
        assert on_bus == sj["released_seq"], c
        assert s["released_by_own_sensor"][c] is True
        corners = s["corners"] if s["realtime"]["kept"] else s["ride_not_valid"]["corners"]
        assert corners[c]["transmitted"] == len(on_bus)
        seen.add(tuple(on_bus))
    assert len(seen) == 4  # four triggers deciding on their own corner's y


def test_heave_and_pitch_match_the_offline_full_car(car_run):
    """Within 2 % of the offline full car, on a run that kept real time; a run that did
    not says so (exit 3, its ride numbers set aside) and the test reports its reasons."""
    out, s, p, _ = car_run
    rig = np.load(out / "rig.npz")
    assert rig["t"].size == 10_000 and rig["acc"].shape == (10_000, 3)
    # the rig applied each corner's own commands (values its loop computed, exactly: the
    # rig I/O carries float64), or zero (a stale command, the power stage's watchdog);
    # another corner's commands almost never match (checked against the next corner's)
    for j, c in enumerate(fr.CORNERS):
        mine = [np.load(out / f"actuator-{k}.npz")["u"] for k in (c, fr.CORNERS[(j + 1) % 4])]
        ru = rig["u"][:, j]
        own, other = (np.isin(ru, u) | (ru == 0.0) for u in mine)
        assert np.mean(own) > 0.999 and np.mean(other) < 0.2, (c, np.mean(own), np.mean(other))
        assert np.max(np.abs(ru)) > 100.0  # N: the corner was actively controlled
    load_ = s["bus_load"]["bus_load_percent"]
    assert all(fr.corner_name(fr.SENSOR_SAMPLE, c) in load_ for c in fr.CORNERS)
    s = ride_numbers(s, p.returncode)  # a run that did not keep real time proves nothing here
    # the offline figures are recomputed here, not taken from the run's own summary
    from can_hil.commands.options import is_full
    from can_hil.control import controller
    from can_hil.model.scenario import load
    from can_hil.sim.metrics import rms
    from can_hil.sim.vehicle import simulate_vehicle

    sc = load(SCENARIO)
    assert is_full(sc)
    off = simulate_vehicle(sc, controller.load("paper"))
    pas = simulate_vehicle(sc, None)
    for j, key in ((0, "heave"), (1, "pitch")):
        emu, ref = rms(rig["acc"][:, j]), rms(off.acc[:, j])
        assert abs(emu / ref - 1) < 0.02, (key, emu, ref)
        assert s["rms_vs_offline_percent"][key] == pytest.approx(100 * (emu / ref - 1))
        assert emu < rms(pas.acc[:, j])  # still better than passive
    assert s["heave_rms_mps2"] == pytest.approx(rms(rig["acc"][:, 0]))
    # the offline replay of the run's own network events (recomputed here): what is left
    # of the difference is the emulator's timing, and in virtual time there is none
    from can_hil.emulator.vehicle_replay import replay_vehicle

    rp = replay_vehicle(sc, controller.load("paper"), out)
    assert rp is not None and rp == s["replay"]
    for j, key in enumerate(("heave_rms_mps2", "pitch_rms_radps2", "roll_rms_radps2")):
        assert rms(rig["acc"][:, j]) == pytest.approx(rp[key], rel=1e-9, abs=0.0), key
    assert all(v == 0 for v in rp["trigger_disagreements"].values()), rp
    # the rig applied each corner's own commands (values its loop computed, exactly: the
    # rig I/O carries float64), or zero (a stale command, the power stage's watchdog);
    # another corner's commands almost never match (checked against the next corner's)
    for j, c in enumerate(fr.CORNERS):
        mine = [np.load(out / f"actuator-{k}.npz")["u"] for k in (c, fr.CORNERS[(j + 1) % 4])]
        ru = rig["u"][:, j]
        own, other = (np.isin(ru, u) | (ru == 0.0) for u in mine)
        assert np.mean(own) > 0.999 and np.mean(other) < 0.2, (c, np.mean(own), np.mean(other))
        assert np.max(np.abs(ru)) > 100.0  # N: the corner was actively controlled
    for k in ("pitch_rms_radps2", "roll_rms_radps2", "corners", "transmission_rate"):
        assert k in s


def test_the_printed_summary_starts_with_the_verdict(car_run):
    """The text form of this run's summary: the verdict first; the heave and pitch
    against offline only when real time was kept, else the reasons and the timing."""
    from can_hil.emulator.vehicle_summary import format_vehicle_run

    _, s, _, _ = car_run
    text = format_vehicle_run(s)
    lines = text.splitlines()
    v = s["realtime"]
    assert lines[0].startswith(f"verdict: {v['verdict']}")
    for label in v["nodes"]:  # a timing row per node
        assert any(ln.split()[:1] == [label] for ln in lines if ln.startswith("    ")), label
    if v["kept"]:
        assert "heave RMS" in text and "ride numbers: not valid" not in text
    else:
        assert [ln[4:] for ln in lines[1 : 1 + len(v["reasons"])]] == v["reasons"]
        assert "heave RMS" not in text and all("offline" not in ln for ln in lines[:-1])
        assert "ride numbers: not valid" in lines[-1]


def test_clean_shutdown(car_run):
    """Only this run's resources: other runs on the machine create and delete theirs."""
    out, s, _, pid = car_run
    ns = s["bus"].rpartition("network namespace ")[2]
    assert ns.startswith("canhil-") and ns not in list_netns()  # the namespace is gone
    # the rig I/O block, named canhil-<pid of can-hil run>-<random>, is unlinked
    assert not [b for b in shm_blocks() if b.startswith(f"canhil-{pid}-")]
    assert own_procs(out) == []


def test_bad_corner_refused_with_one_line(tmp_path):
    """Refused before the node opens a bus: exit 2, one line naming the choices."""
    p = run_cli(
        "ecu",
        "sensor",
        "--scenario",
        SCENARIO,
        "--corner",
        "XL",
        "--out",
        str(tmp_path),
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "FL, FR, RL, RR" in p.stderr, p.stderr
    p = run_cli("ecu", "sensor", "--scenario", "bump", "--corner", "FL", timeout=60)
    assert p.returncode == 2 and "only on a full-vehicle scenario" in p.stderr
    assert p.stderr.strip().count("\n") == 0


def test_one_actuator_ecu_per_corner(tmp_path):
    """--actuator-ecus per-corner: four actuator processes, one loop each (11 in all);
    a shorter run (4 s, the bump and the rear axle's) against the offline car and its
    own replay.  In real time its timing is worse than one four-loop process
    (docs/vehicle.md), which is the default; here in virtual time."""
    p = run_cli(
        "run",
        "--scenario",
        SCENARIO,
        "--controller",
        "paper",
        "--actuator-ecus",
        "per-corner",
        "--duration",
        "4",
        "--out",
        str(tmp_path),
        "--json",
        *VIRTUAL,
        timeout=RUN_TIMEOUT_S,
    )
    assert p.returncode == 0, p.stderr
    assert "11 processes ready" in p.stderr
    s = json.loads(p.stdout)
    check_exit(p.returncode, s)
    log = buslog.read(tmp_path / "bus.log")
    for c in fr.CORNERS:
        assert (tmp_path / "logs" / f"actuator-{c}.log").exists()
        a = json.loads((tmp_path / f"actuator-{c}.json").read_text())
        assert a["loops_in_process"] == 1 and a["corner"] == c and a["rejected"] == {}
        assert set(s["realtime"]["nodes"]) >= {f"actuator-{c}", f"sensor-{c}"}
    ride_numbers(s, p.returncode)  # virtual time: its verdict holds on any host
    for c in fr.CORNERS:
        ch = s["bus_checks"][c]
        assert ch["lost"] == 0 and ch["duplicated"] == 0 and ch["in_order"], (c, ch)
        assert ch["delays_out_of_bounds"] == 0, (c, ch)
        assert late_ones_reached_the_shaper_late(tmp_path, log, c) == 0
        assert s["released_by_own_sensor"][c] is True
    for key in ("heave", "pitch"):
        assert abs(s["rms_vs_offline_percent"][key]) < 5.0, s["rms_vs_offline_percent"]
        assert abs(s["rms_vs_replay_percent"][key]) < 1e-7, s["rms_vs_replay_percent"]
