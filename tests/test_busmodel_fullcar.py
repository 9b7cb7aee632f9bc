"""The full vehicle on the CAN bus model, offline: four corners' samples on one bus.

Each corner's SensorSample<c> (0x082, 0x084, 0x086, 0x088, DBC lengths) arbitrates
with the other corners' and the background (control/busdelay.py VehicleBusDelay,
sim/vehicle.py); the response-time analysis runs per corner before the run.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from can_hil.can import frames as fr
from can_hil.control import controller
from can_hil.control.busdelay import CORNER_SAMPLE_IDS, VehicleBusDelay
from can_hil.errors import InputError
from can_hil.model.network import CanBusConfig
from can_hil.model.scenario import load
from can_hil.model.vehicle import CORNERS
from can_hil.sim.vehicle import simulate_vehicle
from can_hil.sim.vehicle_metrics import vehicle_summary

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "scenarios/vehicle-bump-canbus.toml")
H, TAU_M, TAU_M_MAX = 0.020, 0.010, 0.050


def test_corner_frames_are_the_dbcs():
    assert CORNER_SAMPLE_IDS == (0x082, 0x084, 0x086, 0x088)
    d = VehicleBusDelay(CanBusConfig(), H, TAU_M, TAU_M_MAX, seed=0)
    names = {f[1]: f for f in d.frames}
    for c in CORNERS:
        for base, cyc in (
            (fr.SENSOR_SAMPLE, None),
            (fr.SENSOR_ALIVE, 0.1),
            (fr.ACTUATOR_STATUS, 0.02),
        ):
            f = names[fr.corner_name(base, c)]
            assert f[0] == fr.frame_id(f[1]) and f[2] == 8 and f[4] == cyc
    # the full car's bus: no quarter-car data path, no shaper re-emissions
    ids = {f[0] for f in d.frames}
    assert not ids & {0x080, 0x081, 0x090, 0x0A0, 0x083, 0x085, 0x087, 0x089}
    assert 0x0C0 in ids
    # the background avoids every DBC identifier
    assert not {m.can_id for m in d.background} & set(fr.frame_id(n) for n in names)


def test_per_corner_analysis_grows_with_the_identifier():
    d = VehicleBusDelay(CanBusConfig(), H, TAU_M, TAU_M_MAX, seed=0)
    w = [a.worst_delay_s for a in d.analyses]
    assert [a.frame for a in d.analyses] == [f"SensorSample{c}" for c in CORNERS]
    assert w == sorted(w) and len(set(w)) == 4  # each corner waits for those below it
    # one 8-byte frame of worst-case length (135 bits) more interference per corner
    c8 = 135 / 500e3
    assert np.diff(w) == pytest.approx([c8] * 3, abs=1e-9)
    assert d.analysis is d.analyses[-1] and all(x <= TAU_M_MAX for x in w)


def _run(sc_path: str = SCENARIO, **net):
    sc = load(sc_path)
    if net:
        sc = replace(sc, canbus=replace(sc.canbus, **net))
    return sc, simulate_vehicle(sc, controller.load("paper"))


@pytest.fixture(scope="module")
def bump():
    return _run()


def test_offline_per_corner_delays_lie_within_the_analysed_bounds(bump):
    sc, res = bump
    net = res.network
    assert net is not None and net["law"] == "canbus"
    for j, c in enumerate(CORNERS):
        seq, tau = net["delays"][c].T
        a = net["analysis"][c]
        assert seq.size == res.transmitted[j] > 10, c  # every release crossed the bus once
        assert np.all(np.diff(seq) > 0)  # in order
        assert np.all(tau >= a["best_delay_s"] - 1e-12), c
        assert np.all(tau <= a["worst_delay_s"] + 1e-12), c
        assert np.all((TAU_M <= tau) & (tau <= TAU_M_MAX)), c
    load_ = net["bus_load"]["bus_load_percent"]
    assert load_["background"] == pytest.approx(40.0, abs=0.5)
    assert set(load_) == {"background", "RunControl"} | {
        fr.corner_name(b, c)
        for c in CORNERS
        for b in (fr.SENSOR_SAMPLE, fr.SENSOR_ALIVE, fr.ACTUATOR_STATUS)
    }
    s = vehicle_summary(sc, res)["network"]["corners"]
    for c in CORNERS:
        v = s[c]
        assert v["delays_out_of_bounds"] == 0
        assert v["delay_min_s"] <= v["delay_median_s"] <= v["delay_p99_s"] <= v["delay_max_s"]
        assert v["delay_max_s"] <= v["analysed_worst_s"]


def _same_instant_order(net) -> int:
    """Check: at every instant, the corners released then are delivered in ID order.
    Returns how many instants had two or more corners on the bus."""
    by_seq: dict[int, list[tuple[int, float]]] = {}
    for j, c in enumerate(CORNERS):
        for q, tau in net["delays"][c]:
            by_seq.setdefault(int(q), []).append((j, tau))
    n = 0
    for q, xs in by_seq.items():
        if len(xs) < 2:
            continue
        n += 1
        xs.sort()
        taus = [t for _, t in xs]
        # a lower identifier queued at the same instant goes first: strictly earlier
        assert all(b > a for a, b in zip(taus, taus[1:], strict=False)), (q, xs)
    return n


def test_a_lower_identifier_is_never_delayed_behind_a_higher_one_of_the_same_instant(bump):
    _, res = bump
    assert _same_instant_order(res.network) > 20


def test_arbitration_stays_exact_when_samples_wait_past_the_next_instant():
    """A slow bus (30 kbit/s, 40 % background): queueing up to 22.5 ms, more than h, so a
    corner's sample can still wait when the next instant's samples are queued.  Every
    transmission on the modeled bus obeys arbitration: no frame starts while a lower
    identifier queued by then is still waiting (the lazy horizon's point)."""
    sc = load(SCENARIO)
    sc = replace(sc, duration_s=4.0, canbus=replace(sc.canbus, bitrate=30e3))
    d = VehicleBusDelay(sc.canbus, H, TAU_M, TAU_M_MAX, seed=0)
    assert d.analyses[-1].response.r_s > H
    rec: list = []
    adv = d.bus.advance

    def spy(until):
        out = adv(until)
        rec.extend(out)
        return out

    d.bus.advance = spy  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    got: list = []
    k = 0
    while k * H < 10.0:
        for j in range(4):
            if rng.random() < 0.7:
                d.offer(j, k * H, k)
        got += d.advance((k + 1) * H + d.base - 1e-9)
        k += 1
    start = np.array([t.start for t in rec])
    queue = np.array([t.frame.t_queue for t in rec])
    ids = np.array([t.frame.can_id for t in rec])
    assert np.all(np.diff(start) > 0)
    # for each transmission, every frame waiting at its start has a higher ID (or the
    # same ID queued later); checked against the sample frames (the corners')
    samp = np.isin(ids, CORNER_SAMPLE_IDS)
    si, sq, ss = ids[samp], queue[samp], start[samp]
    for t_id, t_start in zip(ids, start, strict=True):
        waiting = (sq <= t_start) & (ss > t_start)
        assert np.all(si[waiting] >= t_id), (t_id, t_start)
    # some samples did wait past the next instant's queue time
    taus = np.array([g[3] for g in got])
    assert np.sum(taus - d.base > H) > 0
    for j in range(4):
        mine = [g for g in got if g[0] == j]
        assert [g[2] for g in mine] == sorted(g[2] for g in mine)  # each corner in order
        assert all(g[3] <= d.analyses[j].worst_delay_s + 1e-12 for g in mine)
    # and the closed loop runs on that bus with every delay inside its corner's bound
    res = simulate_vehicle(sc, controller.load("paper"))
    assert res.network is not None
    for c in CORNERS:
        tau = res.network["delays"][c][:, 1]
        assert tau.size > 0 and np.all(tau <= res.network["analysis"][c]["worst_delay_s"])
    _same_instant_order(res.network)


def test_an_overloaded_full_car_is_refused_though_the_quarter_car_passes():
    # 48 ms base latency at 40 % of 500 kbit/s: the quarter car's sample ends by 49.4 ms,
    # the full car's RR waits for FL, FR, RL too: 50.21 ms > tau_M
    cfg = CanBusConfig(base_latency_s=0.048)
    from can_hil.control.busdelay import CanBusDelay

    assert CanBusDelay(cfg, H, TAU_M, TAU_M_MAX).analysis.worst_delay_s <= TAU_M_MAX
    with pytest.raises(InputError, match=r"SensorSampleRR \(0x088\) 50\.210 ms .* exceeds tau_M"):
        VehicleBusDelay(cfg, H, TAU_M, TAU_M_MAX)
    # four corners' samples alone overload a 25 kbit/s bus: no bound at all
    with pytest.raises(InputError, match="network.delay canbus: .*no response-time bound"):
        VehicleBusDelay(CanBusConfig(bitrate=25e3, background_load=0.1), H, TAU_M, TAU_M_MAX)


def test_cli_refuses_the_overloaded_full_car_in_one_line(tmp_path, run_cli):
    p = tmp_path / "over.toml"
    p.write_text(
        Path(SCENARIO)
        .read_text()
        .replace("# base_latency_s = 0.010", "base_latency_s = 0.048 #")
        .replace("duration_s = 10.0", "duration_s = 1.0")
    )
    r = run_cli("simulate", "--scenario", str(p), "--controller", "paper")
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "SensorSampleRR (0x088)" in lines[0] and "exceeds tau_M 50 ms" in lines[0]
    # the same file on the quarter car runs
    r = run_cli("simulate", "--scenario", str(p), "--controller", "paper", "--vehicle", "quarter")
    assert r.returncode == 0, r.stderr


def test_cli_prints_the_analysis_before_and_the_distribution_after(tmp_path, run_cli):
    r = run_cli("simulate", "--scenario", SCENARIO, "--controller", "paper")
    assert r.returncode == 0, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 4 and all("worst-case response" in ln for ln in err)
    for c in CORNERS:
        row = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith(f"{c} delay"))
        assert "min / median / p99 / max" in row and "analysed worst" in row
    assert "bus load (model)" in r.stdout and ", background " in r.stdout


# --- the shaper on the full car's model, without processes or buses (canbus_shaper.py)


def test_shaper_queues_each_corner_at_its_own_id_and_delivers_in_id_order():
    from can_hil.emulator.canbus_shaper import CanBusShaper

    t0 = 100.0
    sh = CanBusShaper(H, TAU_M, TAU_M_MAX, seed=0, t0=t0, cfg=CanBusConfig(), full=True)
    assert [a.frame for a in sh.law.analyses] == [f"SensorSample{c}" for c in CORNERS]
    rng = np.random.default_rng(1)
    frames = []
    for i in range(1, 200):  # every instant a random set of corners, sent 0.5-3 ms late
        for c in CORNERS:
            if rng.random() < 0.6:
                rx = t0 + i * H + float(rng.uniform(0.0005, 0.003))
                frames.append((rx, fr.encode_sensor_sample(i, 0.1, 0.001, i % 16, corner=c)))
    frames.sort(key=lambda f: f[0])
    for rx, msg in frames:
        sh.advance(rx)
        sh.observe(msg, rx)
        sh.offer(msg, rx)
    t = frames[-1][0]
    while t < t0 + 200 * H + 0.1:
        t += 0.001
        sh.advance(t)
    out = sh.pop_due(1e9)
    assert len(out) == len(frames) and sh.dropped == {} and sh.queued_late_corner == {}
    assert sh.modeled["background"] > 1000
    by_seq: dict[int, list[tuple[int, float]]] = {}
    for m, seq, sent, _tau, due in out:
        _, c = fr.corner_of_id(m.arbitration_id, fr.SENSOR_SAMPLE_DELIVERED)
        j = CORNERS.index(c)
        a = sh.law.analyses[j]
        assert a.best_delay_s - 1e-12 <= due - sent <= a.worst_delay_s + 1e-12
        by_seq.setdefault(seq, []).append((j, due))
    dues = [due for *_, due in out]
    assert dues == sorted(dues)  # the shaper's queue stays in due order across corners
    n = 0
    for xs in by_seq.values():
        xs.sort()
        n += len(xs) > 1
        assert all(b[1] > a[1] for a, b in zip(xs, xs[1:], strict=False)), xs
    assert n > 50
