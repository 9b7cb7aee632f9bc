"""The emulator on a real SocketCAN vcan0 with the real can-utils candump recording.

Runs where vcan0 exists: a Linux host, or the UML guest of the vcan tier
(.ci/vcan-tier, docs/vcan.md).  The guest has one CPU and ~20-70 us syscalls,
too slow for two 1 kHz loops beside four other processes, so there the
scenario is the paper's bump at a 2 ms step (scenarios/bump-2ms.toml), with
plain sleeps (CAN_HIL_SPIN_S=0), SCHED_FIFO for the shaper only and a 3 ms
shaper guard against its wake-up jitter; on a real host it is the 1 ms bump
with the defaults.  Same assertions either way.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from can_hil.can import buslog
from can_hil.emulator import delivery, stallmon, verdict
from rt_verdict import check_exit, require_real_time

pytestmark = pytest.mark.vcan
ROOT = Path(__file__).resolve().parents[2]


def in_uml() -> bool:
    try:
        return "User Mode Linux" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


def run(channel: str, out: Path, *extra: str) -> tuple[subprocess.CompletedProcess, dict]:
    env = {**os.environ, "CAN_INTERFACE": "socketcan", "CAN_CHANNEL": channel}
    scenario = "bump"
    if in_uml():
        # SCHED_FIFO for the shaper alone (it sleeps, never spins), a 3 ms jitter guard
        env.update(
            {
                "CAN_HIL_RT": os.environ.get("CAN_HIL_RT", "1"),
                "CAN_HIL_SPIN_S": "0",
                "CAN_HIL_SHAPER_GUARD_S": "0.003",
                # a guest-side monitor does not see the host deschedule one guest
                # process, and its wake-ups load the one CPU: the shaper's own
                # record is the witness here (docs/vcan.md)
                "CAN_HIL_STALLMON": "0",
            }
        )
        scenario = str(ROOT / "scenarios" / "bump-2ms.toml")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "can_hil.cli",
            "run",
            "--scenario",
            scenario,
            "--out",
            str(out),
            "--quiet",
            "--json",
            *extra,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode in (0, 3), p.stderr[-3000:]
    s = json.loads(p.stdout)
    check_exit(p.returncode, s)  # 3: the run did not keep real time, and says so
    return p, s


MAX_STALL_S = 0.1  # one host stall longer than this froze every loop of the run


def too_busy(s: dict) -> bool:
    """The host stalled the guest so much that the run cannot be judged: more than a
    tenth of the deliveries late during stalls, or one stall over MAX_STALL_S (seen:
    0.58 s with the host's two CPUs saturated; rig, sensor and actuator all froze)."""
    c = s["bus_checks"]
    hs = c.get("host_stalls") or {}
    return (
        c["delays_late_during_stalls"] > 0.1 * c["genuine_delivered"]
        or hs.get("max_s", 0.0) > MAX_STALL_S
    )


def judged_run(channel: str, folder, *extra: str) -> tuple[Path, dict]:
    """A run judged as it is; where the host was too busy to judge it by (too_busy),
    run again, at most twice more.  folder(attempt) gives each attempt's folder."""
    for attempt in range(3):
        out = folder(attempt)
        p, s = run(channel, out, *extra)
        c = s["bus_checks"]
        print(
            f"attempt {attempt}: {c['delays_out_of_bounds']} delays out of bounds, "
            f"{c['delays_late_during_stalls']} late during host stalls {c['host_stalls']}"
        )
        if not too_busy(s):
            break
    return out, s


@pytest.fixture(scope="module")
def bump(vcan_channel, tmp_path_factory):
    """One bump run (judged_run)."""
    return judged_run(vcan_channel, lambda a: tmp_path_factory.mktemp(f"vcan-bump-{a}"))


def test_candump_log_decodes_only_released_samples_in_bounds(bump):
    out, s = bump
    assert s["bus_log"] == "candump.log"  # the real can-utils candump recorded it
    text = (out / "candump.log").read_text().splitlines()
    line = re.compile(r"^\(\d+\.\d{6}\) vcan0 [0-9A-F]{3}#[0-9A-F]{0,16}$")
    assert len(text) > 100 and all(line.match(ln) for ln in text), text[:3]
    log = buslog.read(out / "candump.log")
    assert log.errors == {}  # every frame decodes through the DBC
    sensor = [json.loads(p.read_text()) for p in out.glob("sensor-*.json")]
    released = [q for _, q, _ in log.released]
    assert released == sensor[0]["released_seq"]
    assert 10 < len(released) < 0.6 * sensor[0]["sampled"], sensor[0]
    # the shaper's logic: every requested delay within [tau_m + guard, tau_M - guard]
    rows = np.loadtxt(out / "shaper_delays.csv", delimiter=",", skiprows=1, ndmin=2)
    g = s["shaper"]["guard_s"]
    assert len(rows) == len(released), (len(rows), len(released))
    assert np.all((0.010 + g - 1e-9 <= rows[:, 2]) & (rows[:, 2] <= 0.050 - g + 1e-9)), rows
    if in_uml():
        stalls = stallmon.from_shaper_log(out / "shaper_delays.csv", log.t0)
    else:  # on a real host the independent stall monitor is the witness
        stalls = stallmon.load(out)
        assert stalls is not None and stalls["sched_fifo"], stalls
        assert stalls["loops"] > 0.9 * 10.0 / stalls["period_s"], stalls
    c = delivery.delivery_check(log, 0.02, 0.010, 0.050, stalls)
    assert c["lost"] == c["duplicated"] == c["foreign"] == 0, c
    assert c["in_order"] and c["same_sequence"], c
    # never early; late only by the stalls the witness saw, and by no more than them:
    # a requested delay out of bounds, or a send later than the shaper logged, fails
    assert c["delays_below_min"] == 0, (c, s["shaper"])
    assert c["delays_out_of_bounds_unexplained"] == 0, (c, s["shaper"])
    assert c["delays_late_during_stalls"] <= 0.1 * c["genuine_delivered"], c


def check_against_offline(s: dict) -> None:
    """The emulated RMS against the offline loop replaying the run's own releases and
    arrivals (deterministic: what is left is the emulator's own error), and against the
    offline loop with its own seeded delays and trigger (statistical: delay realizations
    alone spread the bump's RMS by about +-2 %, and in the slow guest a sample the sensor
    takes a step late changes the trigger's decisions; measured up to 5.6 %, and 17.6 %
    with the host's two CPUs saturated by other jobs).  Only on a run that kept real
    time; one that did not is reported with its verdict's reasons."""
    require_real_time(s)
    print(
        f"RMS {s['rms_accel_mps2']:.4f}: {s['rms_vs_replay_percent']:+.2f} % vs its replay "
        f"{s['replay']}; {s['rms_vs_offline_percent']:+.2f} % vs offline"
    )
    assert s["replay"]["unmatched"] == 0, s["replay"]
    assert abs(s["rms_vs_replay_percent"]) < 2.0, s["replay"]
    assert abs(s["rms_vs_offline_percent"]) < (10.0 if in_uml() else 5.0)


def test_hil_result_agrees_with_offline(bump):
    out, s = bump
    check_against_offline(s)
    assert s["rms_accel_mps2"] < s["passive_rms_accel_mps2"]
    rig = np.load(out / "rig.npz")
    assert rig["t"].size == round(10.0 / s["step_s"])


def test_virtual_time_on_vcan_equals_its_replay(vcan_channel, tmp_path):
    """The same processes on the real vcan0 in lock-step virtual time: the guest's coarse
    timers and the host's load cannot move a step, so the run equals the offline replay
    of its own network events and delivers every frame in [tau_m, tau_M]."""
    p, s = run(vcan_channel, tmp_path, "--clock", "virtual", "--duration", "4")
    assert p.returncode == 0 and s["realtime"]["verdict"] == verdict.VIRTUAL, s["realtime"]
    c = s["bus_checks"]
    assert c["lost"] == 0 and c["delays_out_of_bounds"] == 0 and c["in_order"], c
    assert s["replay"]["unmatched"] == 0, s["replay"]
    assert abs(s["rms_vs_replay_percent"]) < 1e-7, s["replay"]
    assert abs(s["rms_vs_offline_percent"]) < 5.0, s["rms_vs_offline_percent"]


def test_fault_injection_on_vcan(vcan_channel, tmp_path):
    # restart early, and run 15 s: a Python process takes seconds to start inside the
    # guest (3-5 s of imports, more when the host is busy), and the actuator leaves the
    # safe state only once the restarted sensor's heartbeats arrive
    p, s = run(
        vcan_channel,
        tmp_path,
        "--duration",
        "15",
        "--inject",
        "bad-frames@1.5",
        "--inject",
        "kill-sensor@2:2.5",
    )
    a = s["actuator"]
    for kind in ("unknown_id", "wrong_dlc", "e2e_crc", "out_of_range"):
        assert a["rejected"].get(kind, 0) >= 1, a["rejected"]
    ev = [e[1] for e in a["events"]]
    assert ev and ev[0] == "enter_safe" and "exit_safe" in ev, (a["events"], a["rejected"])
    acc = np.load(tmp_path / "actuator.npz")
    assert np.all(acc["u"][acc["mode"] == 1] == 0.0)
    log = buslog.read(tmp_path / "candump.log")
    assert set(acc["accepted"][:, 0].astype(int)) <= {q for _, q, _ in log.released}


def test_secoc_bump_and_attacks_on_vcan(vcan_channel, tmp_path):
    """The authenticated bump on a real vcan0: candump records the CAN FD frames, every
    attack is rejected and counted, no released sample is lost."""

    def folder(attempt: int) -> Path:
        (tmp_path / str(attempt)).mkdir()
        return tmp_path / str(attempt)

    tmp_path, s = judged_run(
        vcan_channel, folder, "--secoc", "--secoc-test-key", "--inject", "attacks@0.3"
    )
    assert s["bus_log"] == "candump.log"
    text = (tmp_path / "candump.log").read_text().splitlines()
    fd = re.compile(r"^\(\d+\.\d{6}\) vcan0 (080|081|090)##[0-9A-F][0-9A-F]{40}$")
    ids = {m.group(1) for ln in text if (m := fd.match(ln))}
    assert ids == {"080", "081", "090"}, text[:5]
    rej = s["secoc"]["rejected"]
    print(
        f"secoc {s['secoc']}; released {s['sensor_released']}, applied "
        f"{s['actuator']['accepted_samples']}, gate {s['actuator']['rejected']}"
    )
    # forged, tampered, replay, heartbeat: 4 rejected.  Forged and tampered carry the
    # freshness of a sample the injector saw; if the (slow) guest let the shaper deliver
    # the genuine copy first, they fail the freshness check instead of the MAC
    mac, fresh = rej.get("secoc_mac", 0), rej.get("secoc_freshness", 0)
    assert mac + fresh == 4 and mac >= 1 and fresh >= 1, rej
    # the flood: every flood frame the actuator read was refused (the slow guest sends
    # fewer, and a full socket queue drops some before the actuator reads them)
    sent = re.search(r"sent flood of (\d+) frames", (tmp_path / "logs" / "inject.log").read_text())
    assert sent and 0 < rej.get("invalid_frame", 0) <= int(sent.group(1)), (rej, sent)
    # every released sample due within the run reached the controller (one sent in the
    # last tau_M may arrive after the actuator's last step), and nothing else did
    assert s["samples_due_not_reached"] == [], (
        s["samples_due_not_reached_where"],
        s["bus_checks"],
        rej,
        (tmp_path / "actuator_rejects.csv").read_text()[:2000],
        (tmp_path / "logs" / "inject.log").read_text()[:1000],
    )
    assert s["actuator"]["accepted_samples"] <= s["sensor_released"]
    check_against_offline(s)
