"""The emulator end to end: separate processes on udp_multicast in a private namespace.

Each test runs `can-hil run` in real time (10 s of scene time) and checks the
run from what a user gets: the candump log, the rig's series and the JSON files.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from can_hil.can import buslog
from can_hil.can import frames as fr
from can_hil.can.netns import list_netns
from can_hil.emulator import delivery, stallmon

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

# force the namespace path even on a host that has vcan0
ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.2"}
TAU_M, TAU_M_MAX, H = 0.010, 0.050, 0.020


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "can_hil.cli", *args],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def shm_blocks() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("canhil-*")}


def assert_cleaned_up(out: Path) -> None:
    """This run's namespace and shared-memory block are gone.  Only its own, from its
    logs/resources.json: other runs on the machine create and delete theirs meanwhile."""
    res = json.loads((out / "logs" / "resources.json").read_text())
    assert res["netns"] and res["netns"].startswith("canhil-"), res
    assert res["netns"] not in list_netns()
    assert res["shm"] not in shm_blocks()


@pytest.fixture(scope="module")
def bump_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bump")
    p = run_cli(
        "run", "--scenario", "bump", "--controller", "paper", "--out", str(out), "--quiet", "--json"
    )
    assert p.returncode == 0, p.stderr
    return out, json.loads(p.stdout), p


def test_bump_bus_log_shows_only_released_samples_delivered_in_bounds(bump_run):
    out, summary, _ = bump_run
    log = buslog.read(out / "bus.log")  # the candump log alone
    sensor = [json.loads(p.read_text()) for p in out.glob("sensor-*.json")]
    assert len(sensor) == 1
    released = [s for _, s, _ in log.released]
    assert len(released) == sensor[0]["released"] == len(sensor[0]["released_seq"])
    assert released == sensor[0]["released_seq"]
    assert 10 < len(released) < 250  # well below the 500 samples of time triggering
    assert sensor[0]["sampled"] == 500
    stalls = stallmon.load(out)  # the stall monitor ran through the whole run
    assert stalls is not None and stalls["loops"] > 0.9 * 10.0 / stalls["period_s"], stalls
    c = delivery.delivery_check(log, H, TAU_M, TAU_M_MAX, stalls)
    assert c["lost"] == 0 and c["duplicated"] == 0 and c["foreign"] == 0
    assert c["in_order"] and c["same_sequence"]
    # never early; late only while the machine stalled us, measured independently
    assert c["delays_below_min"] == 0 and TAU_M <= c["delay_min_s"]
    assert c["delays_out_of_bounds_unexplained"] == 0, c
    assert c["delays_late_during_stalls"] <= 0.1 * c["genuine_delivered"], c
    assert log.errors == {}
    assert summary["bus_checks"] == c


def test_bump_rig_matches_offline_and_beats_passive(bump_run):
    out, s, _ = bump_run
    rig = np.load(out / "rig.npz")
    rms = float(np.sqrt(np.mean(rig["accel"] ** 2)))
    # the offline figure is recomputed here, not taken from the run's own summary
    from can_hil.control import controller
    from can_hil.model.scenario import load
    from can_hil.sim.metrics import rms as rms_of
    from can_hil.sim.simulate import simulate

    offline = rms_of(simulate(load("bump"), controller.load("paper")).accel)
    assert abs(rms / offline - 1) < 0.05
    # the offline loop replaying this run's own releases and arrivals: what is left of
    # the difference is the emulator's (float32, measured rho, ECU and rig timing)
    from can_hil.emulator.orchestrator import replay_offline

    rp = replay_offline(load("bump"), controller.load("paper"), out)
    assert rp is not None and rp["unmatched"] == 0, rp
    assert rp["transmitted"] == len(buslog.read(out / "bus.log").released)
    assert abs(rms / rp["rms_accel_mps2"] - 1) < 0.01, (rms, rp)
    assert s["replay"] == rp
    assert rms < s["passive_rms_accel_mps2"]
    assert rig["t"].size == 10_000
    a = json.loads((out / "actuator.json").read_text())
    assert a["rejected"] == {} and a["events"] == [] and a["missing_history"] == 0
    assert a["accepted_samples"] <= len(buslog.read(out / "bus.log").released)
    assert s["samples_due_not_reached"] == []


def test_bump_run_folder_and_cleanup(bump_run):
    out, s, p = bump_run
    for f in (
        "bus.log",
        "rig.npz",
        "shaper_delays.csv",
        "summary.json",
        "actuator.json",
        "fig4_accel.png",
        "fig9_release_instants.png",
    ):
        assert (out / f).stat().st_size > 0, f
    rows = (out / "shaper_delays.csv").read_text().strip().splitlines()
    assert len(rows) - 1 == s["transmitted"]
    assert_cleaned_up(out)  # the namespace and the rig I/O block are gone
    for key in (
        "controller",
        "rms_accel_mps2",
        "peak_accel_mps2",
        "sampled",
        "transmitted",
        "transmission_rate",
        "max_suspension_deflection_m",
        "max_normalized_tyre_load",
        "max_actuator_force_n",
    ):
        assert key in s


def test_dump_and_busload_decode_the_log(bump_run):
    out, s, _ = bump_run
    p = run_cli("dump", str(out / "bus.log"))
    assert p.returncode == 0
    delivered = [ln for ln in p.stdout.splitlines() if "SensorSampleDelivered" in ln]
    assert len(delivered) == s["transmitted"]
    delays = [float(ln.split("delay ")[1].split(" ms")[0]) for ln in delivered]
    assert min(delays) >= 10.0 and max(delays) <= 50.0
    assert "inter-event" in p.stdout and "REJECTED" not in p.stdout
    p = run_cli("busload", str(out / "bus.log"), "--json")
    d = json.loads(p.stdout)
    assert d["released_samples"] == s["transmitted"]
    assert d["share_of_samples_released"] == pytest.approx(s["transmitted"] / 500)
    assert 0 < d["total_bus_load_percent"] < 10
    assert d["frames_per_s"]["SensorAlive"] == pytest.approx(10, rel=0.1)


def test_bad_frames_and_dead_sensor_never_reach_the_controller(tmp_path):
    # eq. 51, as when this test was written: the injector's wrong-counter frame needs a
    # genuine frame just before it, and comfort's trigger can be silent at 2.5 s
    p = run_cli(
        "run",
        "--controller",
        "paper",
        "--out",
        str(tmp_path),
        "--quiet",
        "--json",
        "--inject",
        "bad-frames@2.5",
        "--inject",
        "kill-sensor@4:6",
    )
    assert p.returncode == 0, p.stderr
    a = json.loads((tmp_path / "actuator.json").read_text())
    rej = a["rejected"]
    for kind in (
        "unknown_id",
        "wrong_dlc",
        "e2e_crc",
        "out_of_range",
        "seq_repeated",
        "e2e_counter_wrong_sequence",
    ):
        assert rej.get(kind, 0) >= 1, (kind, rej)
    # every sample that passed the gate is a released frame's sample, value for value
    log = buslog.read(tmp_path / "bus.log")
    released = {
        q: fr.decode(can.Message(arbitration_id=0x80, data=d, is_extended_id=False))
        for _, q, d in log.released
    }
    acc = np.load(tmp_path / "actuator.npz")
    valid = acc["valid_samples"]
    assert len(valid) > 50 and len(set(valid[:, 0])) == len(valid)
    for q, _, _, accel, defl in valid:
        r = released[int(q)]
        assert (accel, defl) == pytest.approx((r["BodyAccel"], r["SuspDefl"]), abs=1e-9)
    # the sensor died at 4 s (its last heartbeat up to 100 ms before): safe state once
    # 250 ms pass without one, back after the restart at 6 s
    ev = a["events"]
    assert [e[1] for e in ev] == ["enter_safe", "exit_safe"]
    assert 4.1 <= ev[0][0] <= 4.4 and 6.0 < ev[1][0] < 9.0
    mode, u = acc["mode"], acc["u"]
    assert np.all(u[mode == 1] == 0.0) and mode.sum() > 1000
    rig = np.load(tmp_path / "rig.npz")
    k_safe = int(ev[0][0] * 1000) + 5
    assert np.all(rig["u"][k_safe : k_safe + 1000] == 0.0)  # a passive suspension meanwhile
    k_back = int(ev[1][0] * 1000)
    assert np.any(acc["accepted"][:, 1] > k_back)  # samples reach the controller again
    assert np.all(mode[k_back + 5 :] == 0)
    # control resumes: once a sample with a non-zero value is accepted, the force
    # is non-zero.  (When the restart comes late, the residual motion can be below
    # the DBC's resolution, every sample decodes as 0.0 and u = 0 is the right answer.)
    values = {int(q): (accel, defl) for q, _, _, accel, defl in valid}
    live = [int(k) for q, k, _ in acc["accepted"] if k > k_back and any(values[int(q)])]
    if live:
        assert np.any(u[live[0] :] != 0.0)
    else:
        assert np.all(u[k_back + 5 :] == 0.0)
    assert len(list(tmp_path.glob("sensor-*.json"))) == 2


def _wait_for(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return False


def _role_pids(role: str, out: Path) -> list[int]:
    """This run's ECU processes of `role` (their command line names its folder `out`;
    other runs may be going on the same machine)."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                cmd = (p / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if (
                b"can_hil.cli" in cmd
                and b"ecu" in cmd
                and role.encode() in cmd
                and any(str(out).encode() in c for c in cmd)
            ):
                pids.append(int(p.name))
    return pids


def test_dead_ecu_aborts_the_run_cleanly(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_hil.cli", "run", "--out", str(tmp_path), "--quiet"],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # the sensor writes its first report at sample 0: every node was READY and the scene
    # is under way (a fixed wait after the processes appear raced the ECUs' start-up)
    assert _wait_for(
        lambda: (tmp_path / "rig.json").exists() or any(tmp_path.glob("sensor-*.json")), 60
    )
    time.sleep(1.0)
    for pid in _role_pids("actuator", tmp_path):
        os.kill(pid, signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "actuator ECU" in err and "died" in err and "Traceback" not in err
    assert _wait_for(
        lambda: not any(_role_pids(r, tmp_path) for r in ("rig", "sensor", "shaper", "bench")), 10
    )
    assert_cleaned_up(tmp_path)


def test_ctrl_c_stops_everything(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "can_hil.cli", "run", "--out", str(tmp_path)],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert _wait_for(lambda: bool(_role_pids("rig", tmp_path)), 60)
    time.sleep(4.0)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err
    assert _wait_for(
        lambda: (
            not any(
                _role_pids(r, tmp_path) for r in ("rig", "sensor", "shaper", "actuator", "bench")
            )
        ),
        10,
    )
    assert_cleaned_up(tmp_path)


def test_secoc_bump_with_attacks(tmp_path, bump_run):
    """The authenticated bump (CAN FD, AES-128-CMAC, the public test key) with every
    attack of issue 13: each rejected and counted in summary.json, no genuine sample
    lost, and the same RMS as the unauthenticated run within the run-to-run spread."""
    p = run_cli(
        "run",
        "--controller",
        "paper",  # as the unauthenticated bump_run it is compared with
        "--out",
        str(tmp_path),
        "--quiet",
        "--json",
        "--secoc",
        "--secoc-test-key",
        "--inject",
        "attacks@0.3",
    )
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    sec = d["secoc"]
    rej = sec["rejected"]
    # forged (next counter/Seq/FV), tampered and spoofed heartbeat fail the MAC; the replay
    # fails the freshness check; the flood (top-priority FD frames) is refused as invalid
    # (forged and tampered fail the MAC when they beat the shaper's genuine copy, as they
    # do here; under heavy load the genuine copy may win, then they fail the freshness)
    mac, fresh = rej.get("secoc_mac", 0), rej.get("secoc_freshness", 0)
    assert mac + fresh == 4 and mac >= 1 and fresh >= 1, rej
    assert rej.get("invalid_frame", 0) >= 100, rej
    # every released sample due within the run reached the controller, nothing else did
    assert d["samples_due_not_reached"] == [], d["actuator"]
    assert d["actuator"]["accepted_samples"] <= d["sensor_released"], d["actuator"]
    assert d["bus_checks"]["lost"] == 0
    rms0 = bump_run[1]["rms_accel_mps2"]
    assert abs(d["rms_accel_mps2"] / rms0 - 1) < 0.02, (d["rms_accel_mps2"], rms0)
    # the log shows the authenticated frames as CAN FD
    fd = [m for m in can.CanutilsLogReader(str(tmp_path / "bus.log")) if m.is_fd]
    assert {m.arbitration_id for m in fd} >= {0x080, 0x081, 0x090}
    assert all(len(m.data) == 20 for m in fd if m.arbitration_id in (0x080, 0x081, 0x090))


def test_secoc_sensor_restart_resynchronises(tmp_path):
    """The authenticated data path across a sensor ECU killed at 4 s and restarted at
    5 s: the actuator falls back to the safe state, the restarted sensor continues its
    persisted freshness counter (and sends its sync PDU), so no genuine frame before
    or after the restart fails the MAC or freshness check, and control resumes."""
    p = run_cli(
        "run",
        "--controller",
        "paper",
        "--out",
        str(tmp_path),
        "--quiet",
        "--json",
        "--secoc",
        "--secoc-test-key",
        "--duration",  # a restarted Python process may take seconds to import on a busy host
        "15",
        "--inject",
        "kill-sensor@4:5",
    )
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["secoc"]["rejected"] == {}, d["secoc"]
    ev = d["actuator"]["events"]
    assert [e[1] for e in ev] == ["enter_safe", "exit_safe"], ev
    assert 4.1 <= ev[0][0] <= 4.4 and 5.0 < ev[1][0] < 14.5, ev
    assert len(list(tmp_path.glob("sensor-*.json"))) == 2
    acc = np.load(tmp_path / "actuator.npz")
    k_back = int(ev[1][0] / 0.001)
    assert np.any(acc["accepted"][:, 1] > k_back)  # authenticated samples applied again
    assert np.all(acc["u"][acc["mode"] == 1] == 0.0)
    # the E2E counter restarts with the sensor: the gate takes RESYNC_AFTER frames in
    # a row to follow it (by design, as a forged counter jump must not move it), so
    # only the restarted sensor's first frames may be refused, and only for that
    from can_hil.emulator.actuator_ecu import SampleGate

    rej = d["actuator"]["rejected"]
    assert set(rej) <= {"e2e_counter_wrong_sequence", "e2e_counter_repeated"}, rej
    runs = [json.loads(f.read_text()) for f in tmp_path.glob("sensor-*.json")]
    first_after = min(
        min(r["released_seq"]) for r in runs if r["released_seq"] and r["released_seq"][0] > 200
    )
    lost = d["samples_due_not_reached"]
    assert all(q >= first_after for q in lost) and len(lost) <= SampleGate.RESYNC_AFTER, lost


def test_secoc_needs_a_key(tmp_path):
    env = {k: v for k, v in ENV.items() if k != "CAN_HIL_SECOC_KEY"}
    p = subprocess.run(
        [sys.executable, "-m", "can_hil.cli", "run", "--secoc", "--out", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "no SecOC key" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
