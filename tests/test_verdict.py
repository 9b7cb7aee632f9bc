"""The real-time verdict on synthetic timing records (no processes, no host speed)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from can_hil.emulator import verdict
from can_hil.emulator.realtime import StepClock, save_timing, timing_stats
from can_hil.emulator.verdict import Budget, NodeTiming
from can_hil.errors import InputError

rng = np.random.default_rng(7)


def node(role: str, late_ms: np.ndarray, period_s: float = 0.001, cpu_us: float = 200.0):
    late = np.asarray(late_ms, dtype=float) * 1e-3
    return NodeTiming(role, 100, "step start", period_s, late, np.full(late.size, cpu_us * 1e-6))


def on_time(n: int = 10_000) -> np.ndarray:
    return rng.uniform(0.0, 0.3, n)  # ms


def ok_bus() -> dict:
    return {"bus": {"delays_out_of_bounds": 2, "delays_out_of_bounds_unexplained": 0}}


def test_on_time_nodes_keep_real_time():
    v = verdict.judge([node("rig", on_time()), node("actuator", on_time())], ok_bus())
    v2 = verdict.judge(
        [node("rig", on_time()), node("actuator", on_time()), node("sensor", on_time(500))],
        ok_bus(),
    )
    assert v["kept"] is False and any("sensor: no timing record" in r for r in v["reasons"])
    assert v2["kept"] is True and v2["verdict"] == verdict.KEPT and v2["reasons"] == []
    assert v2["nodes"]["rig"]["steps"] == 10_000 and v2["nodes"]["rig"]["allowed_misses"] == 10
    assert verdict.headline(v2)[0].startswith("verdict: real-time kept")


def test_misses_within_the_share_kept_one_more_is_not():
    late = on_time()
    late[:10] = 2.0  # ten steps 2 ms late: 0.1 % of 10000, within the budget
    nodes = [node("rig", on_time()), node("sensor", on_time(500))]
    assert verdict.judge([*nodes, node("actuator", late)], ok_bus())["kept"]
    late[10] = 2.0
    v = verdict.judge([*nodes, node("actuator", late, cpu_us=1500.0)], ok_bus())
    assert not v["kept"] and v["verdict"] == verdict.NOT_KEPT
    (r,) = v["reasons"]
    assert r.startswith("actuator: 11 of 10000 step starts more than 1 ms late (budget 10)")
    assert "worst 2.0 ms" in r and "CPU per step median 1500 us" in r and "1000 us period" in r


def test_one_step_over_the_hard_limit_is_not_real_time():
    late = on_time()
    late[4321] = 5.5
    v = verdict.judge(
        [node("rig", late), node("actuator", on_time()), node("sensor", on_time(500))], ok_bus()
    )
    assert not v["kept"]
    (r,) = v["reasons"]
    assert "rig:" in r and "1 more than 5 ms" in r and "worst 5.5 ms" in r
    assert v["nodes"]["rig"]["late_max_ms"] == pytest.approx(5.5)


def test_the_shaper_is_judged_by_its_deliveries_not_its_sends():
    shaper = NodeTiming("shaper", 5, "send", float("nan"), np.array([0.02]), np.array([1e-4]))
    nodes = [node("rig", on_time()), node("actuator", on_time()), node("sensor", on_time(500))]
    assert verdict.judge([*nodes, shaper], ok_bus())["kept"]
    bad = {"FL": {"delays_out_of_bounds_unexplained": 0}, "RR": {"delays_out_of_bounds": 3}}
    v = verdict.judge([*nodes, shaper], bad)
    assert not v["kept"] and v["deliveries_out_of_bounds_unexplained"] == {"FL": 0, "RR": 3}
    assert v["reasons"] == [
        "bus: 3 deliveries outside [tau_m, tau_M] that no witnessed host stall explains "
        "(RR 3; budget 0)"
    ]
    assert verdict.judge([*nodes, shaper], bad, Budget(unexplained=3))["kept"]


def test_a_restarted_node_is_judged_per_process():
    a, b = node("sensor", on_time(200)), node("sensor", np.r_[on_time(200), 9.0])
    b.pid = 101
    v = verdict.judge([node("rig", on_time()), node("actuator", on_time()), a, b], ok_bus())
    assert set(v["nodes"]) == {"rig", "actuator", "sensor (pid 100)", "sensor (pid 101)"}
    assert not v["kept"] and v["reasons"][0].startswith("sensor (pid 101): 1 of 201")


def test_budget_parse_and_bad_specs():
    b = Budget.parse("miss_ms=2, hard_ms=20,miss_percent=1")
    assert b == Budget(miss_ms=2.0, miss_percent=1.0, hard_ms=20.0, unexplained=0)
    assert b.allowed(10_000) == 100 and Budget().allowed(999) == 0
    for spec, msg in [
        ("late=1", "bad --rt-budget item"),
        ("miss_ms=x", "not a number"),
        ("hard_ms=-1", ">= 0"),
        ("miss_ms=nan", "finite"),
        ("miss_ms=6", "below miss_ms"),
        ("miss_percent=101", "over 100"),
        ("unexplained=0.5", "not a number"),
    ]:
        with pytest.raises(InputError, match=msg):
            Budget.parse(spec)


def test_set_aside_moves_the_ride_numbers_only_when_not_kept():
    d = {"rms_accel_mps2": 1.0, "rms_vs_offline_percent": 3.0, "bus_checks": {}, "sampled": 5}
    kept = {"kept": True}
    verdict.set_aside(d, kept)
    assert d["rms_accel_mps2"] == 1.0
    verdict.set_aside(d, {"kept": False})
    assert "rms_accel_mps2" not in d and "rms_vs_offline_percent" not in d
    assert d[verdict.RIDE_NOT_VALID]["rms_vs_offline_percent"] == 3.0
    assert d["sampled"] == 5 and d["bus_checks"] == {}


def test_stall_knob_parsed_and_refused():
    import os

    old = os.environ.get(verdict.STALL_ENV)
    try:
        os.environ[verdict.STALL_ENV] = "actuator@1.5:30,sensor-FL@2:5"
        assert verdict.stalls_from_env(3.0) == [("actuator", 1.5, 30.0), ("sensor-FL", 2.0, 5.0)]
        for bad in ("actuator@x:3", "actuator@4:3", "@1:3", "rig@1:0"):
            os.environ[verdict.STALL_ENV] = bad
            with pytest.raises(InputError, match=verdict.STALL_ENV):
                verdict.stalls_from_env(3.0)
    finally:
        if old is None:
            os.environ.pop(verdict.STALL_ENV, None)
        else:
            os.environ[verdict.STALL_ENV] = old


def test_step_clock_records_lateness_and_cpu_time(tmp_path):
    """A step that burns CPU shows as CPU time; one that sleeps past the next due time
    shows as lateness of the next step's start (not as CPU time)."""
    c = StepClock(time.monotonic() + 0.002, 0.002)
    for k in range(6):
        assert c.wait() == k
        if k == 2:
            t = time.thread_time()
            while time.thread_time() - t < 0.003:  # 3 ms of CPU
                pass
        if k == 4:
            time.sleep(0.008)  # asleep through the next due time
    s = c.stats()
    assert s["steps"] == 6 and s["cpu_max_us"] >= 3000
    assert c.cpu[2] >= 0.003 and c.cpu[4] < 0.003 and np.isnan(c.cpu[5])
    assert c.late[5] > 0.005  # due 2 ms after step 4, which slept 8 ms
    p = c.save(tmp_path, "rig")
    (n,) = verdict.load(tmp_path)
    assert p.name.startswith("timing-rig-") and n.role == "rig" and n.period_s == 0.002
    assert np.allclose(n.late_s, c.late[:6], atol=1e-6)
    f = verdict.figures(n, Budget())
    assert f["late_over_hard_ms"] >= 1 and f["late_max_ms"] > 5


def test_timing_stats_and_record_round_trip(tmp_path):
    late, cpu = [0.0001, 0.0002, 0.004], [1e-4, 2e-4, float("nan")]
    s = timing_stats(late, cpu, 0.001)
    assert s["deadline_misses"] == 1 and s["jitter_max_ms"] == pytest.approx(4.0)
    assert s["cpu_max_us"] == pytest.approx(200.0)
    save_timing(tmp_path, "shaper", late, cpu, float("nan"), what="send")
    (tmp_path / "timing-rig-1.npz.tmp.npz").write_bytes(b"half")  # ignored
    (n,) = verdict.load(tmp_path)
    assert n.what == "send" and not n.judged
    json.dumps(verdict.judge([n], {}))  # the verdict is JSON


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "can_hil.cli", *args], capture_output=True, text=True, timeout=60
    )


def test_run_documents_exit_status_3_and_refuses_a_bad_budget(tmp_path):
    p = _cli("run", "--help")
    assert p.returncode == 0
    assert "3  the run ended, but not in real time" in p.stdout and "--rt-budget" in p.stdout
    p = _cli("run", "--rt-budget", "hard_ms=0.5", "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and "below miss_ms" in p.stderr, p.stderr
    assert p.stderr.strip().count("\n") == 0 and not (tmp_path / "x").exists()
