"""The emulator end to end: separate processes on udp_multicast in a private namespace.

Each test runs `can-hil run` (10 s of scene time) and checks the run from what a
user gets: the candump log, the rig's series and the JSON files.  The tests of
results run in virtual time (`--clock virtual`: the same processes and bus, time
in lock-step, so the numbers do not depend on the host's load and the run equals
the offline replay of its own network events); those of real-time behaviour
(the stall monitor, a sensor killed and restarted, a dead ECU, Ctrl-C) in real time.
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
from conftest import cli, shm_blocks
from rt_verdict import check_exit, ride_numbers

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root for a private network namespace"),
]

# force the namespace path even on a host that has vcan0
ENV = {**os.environ, "CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": "239.74.163.2"}
TAU_M, TAU_M_MAX, H = 0.010, 0.050, 0.020


def run_cli(
    *args: str, timeout: float = 120, env: dict | None = None
) -> subprocess.CompletedProcess:
    """conftest.cli on this module's bus (udp_multicast in a private namespace)."""
    return cli(*args, timeout=timeout, env={**ENV, **(env or {})})


def assert_cleaned_up(out: Path) -> None:
    """This run's namespace and shared-memory block are gone.  Only its own, from its
    logs/resources.json: other runs on the machine create and delete theirs meanwhile."""
    res = json.loads((out / "logs" / "resources.json").read_text())
    assert res["netns"] and res["netns"].startswith("canhil-"), res
    assert res["netns"] not in list_netns()
    assert res["shm"] not in shm_blocks()


VIRTUAL = ("--clock", "virtual")
# what the injector sends (emulator/inject.py), as the actuator's gate names its rejection
BAD_KINDS = (
    "unknown_id",
    "wrong_dlc",
    "e2e_crc",
    "out_of_range",
    "seq_repeated",
    "e2e_counter_wrong_sequence",
)
BUMP = ("run", "--scenario", "bump", "--controller", "paper", "--quiet", "--json", *VIRTUAL)


@pytest.fixture(scope="module")
def bump_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bump")
    p = run_cli(*BUMP, "--out", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    return out, json.loads(p.stdout), p


def test_bump_bus_log_shows_only_released_samples_delivered_in_bounds(bump_run):
    out, summary, _ = bump_run
    assert summary["clock"] == "virtual"
    log = buslog.read(out / "bus.log")  # the candump log alone
    sensor = [json.loads(p.read_text()) for p in out.glob("sensor-*.json")]
    assert len(sensor) == 1
    released = [s for _, s, _ in log.released]
    assert len(released) == sensor[0]["released"] == len(sensor[0]["released_seq"])
    assert released == sensor[0]["released_seq"]
    assert 10 < len(released) < 250  # well below the 500 samples of time triggering
    assert sensor[0]["sampled"] == 500
    assert stallmon.load(out) is None  # virtual time has no host stalls to witness
    c = delivery.delivery_check(log, H, TAU_M, TAU_M_MAX)
    assert c["lost"] == 0 and c["duplicated"] == 0 and c["foreign"] == 0
    assert c["in_order"] and c["same_sequence"]
    # in virtual time every delivery is within the bounds, whatever the host's load
    assert c["delays_out_of_bounds"] == 0 and TAU_M <= c["delay_min_s"], c
    assert c["delay_max_s"] <= TAU_M_MAX, c
    assert log.errors == {}
    assert summary["bus_checks"] == c


def test_bump_rig_matches_offline_and_beats_passive(bump_run):
    out, s, p = bump_run
    a = json.loads((out / "actuator.json").read_text())
    assert a["rejected"] == {} and a["events"] == [] and a["missing_history"] == 0
    assert a["accepted_samples"] <= len(buslog.read(out / "bus.log").released)
    assert s["samples_due_not_reached"] == []
    ride_numbers(s, p.returncode)  # a run that did not keep real time proves nothing here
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
    # in virtual time nothing is left: the replay equals the run to rounding
    assert rp["trigger_disagreements"] == 0
    assert rms == pytest.approx(rp["rms_accel_mps2"], rel=1e-9, abs=0.0), (rms, rp)
    assert abs(s["rms_vs_replay_percent"]) < 1e-7
    assert s["replay"] == rp
    assert rms < s["passive_rms_accel_mps2"]
    assert rig["t"].size == 10_000
    a = json.loads((out / "actuator.json").read_text())
    assert a["rejected"] == {} and a["events"] == [] and a["missing_history"] == 0
    assert a["accepted_samples"] <= len(buslog.read(out / "bus.log").released)
    assert s["samples_due_not_reached"] == []
    # every step on time: in virtual time a step runs at its instant (to float rounding)
    assert a["timing"]["deadline_misses"] == 0 and a["timing"]["jitter_max_ms"] < 1e-6
    assert rig["t"].size == json.loads((out / "rig.json").read_text())["timing"]["steps"]


def _same_run(a: Path, b: Path, sa: dict, sb: dict) -> None:
    """Two virtual runs of one scenario: the same summary (but for what names the run
    instance: its random run id, namespace, wall-clock times, and the CPU time each node
    measured for its steps), series and bus traffic."""
    skip = {"bus", "wall_time_s", "run_id", "started_at", "stopped_at"}

    def norm(d):  # noqa: ANN001, ANN202
        if isinstance(d, dict):
            return {
                k: norm(v) for k, v in d.items() if k not in skip and not k.startswith("cpu_")
            }
        if isinstance(d, list):
            return [norm(v) for v in d]
        return d

    assert norm(sa) == norm(sb)
    for f in ("rig.npz", "actuator.npz"):
        x, y = np.load(a / f), np.load(b / f)
        assert x.files == y.files
        for k in x.files:
            assert np.array_equal(x[k], y[k]), (f, k)
    la, lb = buslog.read(a / "bus.log"), buslog.read(b / "bus.log")
    # frame for frame, stamp for stamp; RunControl carries the run's random id
    fa = [(t, m.arbitration_id, bytes(m.data)) for t, m, _ in la.frames]
    fb = [(t, m.arbitration_id, bytes(m.data)) for t, m, _ in lb.frames]
    assert len(fa) == len(fb)
    for x, y in zip(fa, fb, strict=True):
        assert x[:2] == y[:2] and (x[2] == y[2] or x[1] == fr.ID_RUN_CONTROL), (x, y)


def test_virtual_run_gives_the_same_results_twice(bump_run, tmp_path):
    out, s, _ = bump_run
    p = run_cli(*BUMP, "--out", str(tmp_path), timeout=300)
    assert p.returncode == 0, p.stderr
    _same_run(out, tmp_path, s, json.loads(p.stdout))


def test_virtual_run_on_one_loaded_core_gives_the_same_results(bump_run, tmp_path):
    """The whole run pinned to CPU 0 beside a busy loop pinned there too: slower in real
    time, the same numbers."""
    out, s, _ = bump_run
    burner = subprocess.Popen(
        ["taskset", "-c", "0", sys.executable, "-c", "while True: pass"],
        start_new_session=True,
    )
    try:
        p = subprocess.run(
            [
                "taskset",
                "-c",
                "0",
                sys.executable,
                "-m",
                "can_hil.cli",
                *BUMP,
                "--out",
                str(tmp_path),
            ],
            env=ENV,
            capture_output=True,
            text=True,
            timeout=900,
        )
    finally:
        burner.kill()
        burner.wait()
    assert p.returncode == 0, p.stderr
    _same_run(out, tmp_path, s, json.loads(p.stdout))


def test_virtual_time_refuses_what_it_cannot_run(tmp_path):
    for spec in ("attacks@0.3",):  # its timing is a real-time race against the shaper
        extra = ("--secoc", "--secoc-test-key")
        p = run_cli(*BUMP, "--out", str(tmp_path), *extra, "--inject", spec, timeout=60)
        assert p.returncode == 2, p.stderr
        errors = [ln for ln in p.stderr.splitlines() if "error" in ln]
        assert len(errors) == 1 and "not in virtual time" in errors[0], p.stderr
        assert "Traceback" not in p.stderr
    assert not (tmp_path / "logs").exists()  # refused before anything started


def test_virtual_bad_frames_and_dead_sensor(tmp_path):
    """The faults of the real-time test above in virtual time: the bad frames rejected,
    the killed sensor's silence (safe state) and its restart (back), at instants that
    do not depend on the host; the replay, with the actuator's safe-state decisions,
    equals the run."""
    args = ("--inject", "bad-frames@2.5", "--inject", "kill-sensor@4:6")
    p = run_cli(*BUMP, "--out", str(tmp_path), *args)
    assert p.returncode == 0, p.stderr
    a = json.loads((tmp_path / "actuator.json").read_text())
    rej = a["rejected"]
    for kind in BAD_KINDS:
        assert rej.get(kind, 0) >= 1, (kind, rej)
    ev = a["events"]
    assert [e[1] for e in ev] == ["enter_safe", "exit_safe"]
    # its last heartbeat was at most 100 ms before 4 s; safe 250 ms later; two heartbeats
    # of the restarted sensor (100 ms apart) bring it back
    assert 4.15 <= ev[0][0] <= 4.25 and 6.1 <= ev[1][0] <= 6.3, ev
    s = json.loads(p.stdout)
    # the restarted sensor's first frames: the E2E gate takes RESYNC_AFTER to follow it
    from can_hil.emulator.actuator_ecu import SampleGate

    lost = s["samples_due_not_reached"]
    assert len(lost) <= SampleGate.RESYNC_AFTER and all(q >= 300 for q in lost), lost
    assert len(list(tmp_path.glob("sensor-*.json"))) == 2
    # nothing the controller saw is left out of the replay: it equals the run
    assert abs(s["rms_vs_replay_percent"]) < 1e-7, s["replay"]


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
    for key in ("controller", "sampled", "transmitted", "transmission_rate", "realtime"):
        assert key in s
    ride = s if s["realtime"]["kept"] else s["ride_not_valid"]  # set aside when not kept
    for key in (
        "rms_accel_mps2",
        "peak_accel_mps2",
        "max_suspension_deflection_m",
        "max_normalized_tyre_load",
        "max_actuator_force_n",
    ):
        assert key in ride


def test_the_printed_summary_starts_with_the_verdict(bump_run):
    """The text form of this run's summary: the verdict first; the RMS against offline
    only when real time was kept, else the reasons, the timing and no ride number."""
    from can_hil.emulator.orchestrator import format_run

    _, s, _ = bump_run
    text = format_run(s)
    lines = text.splitlines()
    v = s["realtime"]
    assert lines[0].startswith(f"verdict: {v['verdict']}")
    for label in v["nodes"]:
        assert any(ln.split()[:1] == [label] for ln in lines if ln.startswith("    ")), label
    if v["kept"]:
        assert "RMS body acceleration" in text and "offline simulator" in text
    else:
        assert [ln[4:] for ln in lines[1 : 1 + len(v["reasons"])]] == v["reasons"]
        assert "RMS body acceleration" not in text and "ride numbers: not valid" in lines[-1]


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
    check_exit(p.returncode, json.loads(p.stdout))
    a = json.loads((tmp_path / "actuator.json").read_text())
    rej = a["rejected"]
    for kind in BAD_KINDS:
        assert rej.get(kind, 0) >= 1, (kind, rej)
    stalls = stallmon.load(tmp_path)  # the stall monitor ran through the whole run
    assert stalls is not None and stalls["loops"] > 0.9 * 10.0 / stalls["period_s"], stalls
    c = delivery.delivery_check(buslog.read(tmp_path / "bus.log"), H, TAU_M, TAU_M_MAX, stalls)
    # never early; late only while the machine stalled us, measured independently
    assert c["delays_below_min"] == 0 and c["delays_out_of_bounds_unexplained"] == 0, c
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
    # the folder says what it holds and why the run stopped, and when
    d = json.loads((tmp_path / "summary.json").read_text())
    assert d["outcome"] == "aborted"
    assert "actuator ECU" in d["reason"] and "died" in d["reason"]
    assert 0.0 <= d["stopped_at_scene_s"] < 10.0 and d["stopped_at"] > d["started_at"]
    assert d["recorded"]["bus_log_frames"] > 0 and d["recorded"]["sensor_samples"] > 0
    assert "bus.log" in d["recorded"]["files_bytes"]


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
    d = json.loads((tmp_path / "summary.json").read_text())
    assert d["outcome"] == "interrupted" and "SIGINT" in d["reason"]
    # None: interrupted before the scene started (the nodes were still starting)
    assert d["stopped_at_scene_s"] is None or 0.0 <= d["stopped_at_scene_s"] < 10.0


def test_secoc_bump_with_attacks(tmp_path, bump_run):
    """The authenticated bump (CAN FD, AES-128-CMAC, the public test key) with every
    attack on the authenticated path: each rejected and counted in summary.json, no genuine sample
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
    d = json.loads(p.stdout)
    check_exit(p.returncode, d)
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
    # the log shows the authenticated frames as CAN FD
    fd = [m for m in can.CanutilsLogReader(str(tmp_path / "bus.log")) if m.is_fd]
    assert {m.arbitration_id for m in fd} >= {0x080, 0x081, 0x090}
    assert all(len(m.data) == 20 for m in fd if m.arbitration_id in (0x080, 0x081, 0x090))
    # the RMS against the unauthenticated run: both runs must have kept real time
    ride_numbers(bump_run[1], bump_run[2].returncode)
    ride_numbers(d, p.returncode)
    rms0 = bump_run[1]["rms_accel_mps2"]
    assert abs(d["rms_accel_mps2"] / rms0 - 1) < 0.02, (d["rms_accel_mps2"], rms0)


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
    d = json.loads(p.stdout)
    check_exit(p.returncode, d)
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


def test_a_node_stopped_past_its_deadlines_makes_the_run_say_so(tmp_path):
    """The actuator ECU stopped for 30 ms at 1.5 s (CAN_HIL_TEST_STALL: SIGSTOP, then
    SIGCONT) misses 30 deadlines of 1 ms by up to 30 ms, whatever the host's speed: the
    run must end with exit status 3, its first line the verdict naming the actuator,
    and no ride number printed or left among the results of summary.json."""
    p = run_cli(
        "run",
        "--controller",
        "paper",
        "--duration",
        "3",
        "--out",
        str(tmp_path),
        env={"CAN_HIL_TEST_STALL": "actuator@1.5:30"},
    )
    assert p.returncode == 3, p.stderr
    assert "stopped the actuator ECU for 30 ms" in p.stderr, p.stderr
    assert "not in real time: exit status 3" in p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].startswith("verdict: not in real time: the ride numbers of this run are not")
    s = json.loads((tmp_path / "summary.json").read_text())
    v = s["realtime"]
    assert v["verdict"] == "not in real time" and not v["kept"]
    act = v["nodes"]["actuator"]
    assert act["late_max_ms"] >= 25.0 and act["late_over_hard_ms"] >= 20, act
    reason = next(r for r in v["reasons"] if r.startswith("actuator: "))
    assert f"worst {act['late_max_ms']:.1f} ms" in reason
    assert s["outcome"] == "not real time" and reason in s["reason"]
    assert s["stopped_at_scene_s"] == 3.0
    assert f"  - {reason}" in lines  # the reasons follow the verdict
    # the timing figures are printed, the comparison with offline is not
    assert any(ln.split()[:1] == ["actuator"] for ln in lines if ln.startswith("    "))
    assert "RMS body acceleration" not in p.stdout and "offline simulator" not in p.stdout
    assert "ride numbers: not valid" in p.stdout
    assert "rms_vs_offline_percent" not in s and "rms_accel_mps2" not in s
    assert s["ride_not_valid"]["rms_vs_offline_percent"] is not None
    check_exit(p.returncode, s)
    assert_cleaned_up(tmp_path)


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


def test_virtual_secoc_bump_equals_the_unauthenticated_run(tmp_path, bump_run):
    """Authentication changes the frames (CAN FD, a MAC), not the values the controller
    gets: in virtual time the authenticated bump has the unauthenticated run's numbers."""
    out, s, _ = bump_run
    p = run_cli(*BUMP, "--out", str(tmp_path), "--secoc", "--secoc-test-key", timeout=300)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["secoc"]["rejected"] == {} and d["secoc"]["accepted"] > 0
    for k in ("rms_accel_mps2", "peak_accel_mps2", "transmitted", "max_actuator_force_n"):
        assert d[k] == s[k], k
    assert np.array_equal(np.load(tmp_path / "rig.npz")["x"], np.load(out / "rig.npz")["x"])
    fd = [m for m in can.CanutilsLogReader(str(tmp_path / "bus.log")) if m.is_fd]
    assert {m.arbitration_id for m in fd} >= {0x080, 0x081, 0x090}
