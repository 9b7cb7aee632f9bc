"""sim/wk.py: the additional methods of ISO 2631-1 6.3 (crest factor, MTVV, VDV) on
hand-computable signals, and their keys in simulate --json, the full vehicle, sweep rows."""

import numpy as np
import pytest

from can_hil.sim import wk

DT = 1e-3


def _sine(f: float, amp: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(round(T / DT)) * DT
    return t, amp * np.sin(2 * np.pi * f * t)


def test_aw_of_a_sine_is_wk_gain_times_rms():
    """a_w of a sine at 1 Hz (|Wk| = 0.482, ISO 2631-1 Table 3) after the filter's start."""
    _, a = _sine(1.0, 2.0, 40.0)
    aw = wk.aw_filter(a, DT)[20000:]
    assert np.sqrt(np.mean(aw**2)) == pytest.approx(0.482 * 2.0 / np.sqrt(2), rel=3e-3)


def test_crest_factor_of_a_weighted_sine_is_sqrt2():
    """The crest factor of the weighted signal of a pure sine (the signal a_w(t) itself)."""
    _, a = _sine(5.0, 1.5, 10.0)  # whole periods, a sample on each crest: rms = amp / sqrt(2)
    d = wk.iso2631_values(
        float(np.sqrt(np.mean(a**2))), float(np.max(np.abs(a))), wk.mtvv(a, DT), wk.vdv(a, DT), 10.0
    )
    assert d["crest_factor"] == pytest.approx(np.sqrt(2), rel=1e-6)


@pytest.mark.parametrize("f,amp,T", [(4.0, 1.0, 10.0), (2.5, 0.3, 8.0), (8.0, 2.0, 3.0)])
def test_vdv_of_a_sine(f, amp, T):
    """integral of A^4 sin^4 over whole periods = A^4 3T/8."""
    _, a = _sine(f, amp, T)
    assert wk.vdv(a, DT) == pytest.approx(amp * (3 * T / 8) ** 0.25, rel=1e-6)


def test_mtvv_of_a_stationary_sine_is_its_rms():
    """The running r.m.s. (tau = 1 s, whole periods in the window) equals A / sqrt(2) from
    the first full window on; before it, it grows from zero (no signal before the record)."""
    _, a = _sine(5.0, 0.8, 6.0)
    r = wk.running_rms(a, DT)
    assert r[1000:] == pytest.approx(0.8 / np.sqrt(2), rel=1e-6)
    assert np.all(r[:900] < 0.8 / np.sqrt(2) * 0.96)
    assert wk.mtvv(a, DT) == pytest.approx(0.8 / np.sqrt(2), rel=1e-3)


def test_running_rms_against_a_direct_window():
    rng = np.random.default_rng(3)
    a = rng.normal(size=3000)
    r = wk.running_rms(a, DT, tau=0.25)
    for k in (0, 100, 249, 250, 1777, 2999):
        lo = max(0, k - 249)
        assert r[k] == pytest.approx(np.sqrt(np.sum(a[lo : k + 1] ** 2) * DT / 0.25), rel=1e-9)


def test_a_single_shock_exceeds_the_limits_and_a_sine_does_not():
    """A half-sine shock of 0.1 s in 20 s of quiet: a_w averages it away, MTVV and VDV
    do not; the ratios pass ISO 2631-1's 1.5 and 1.75.  A stationary sine stays below."""
    T = 20.0
    t = np.arange(round(T / DT)) * DT
    a = np.where((t >= 5.0) & (t < 5.1), 10.0 * np.sin(np.pi * (t - 5.0) / 0.1), 0.0)
    d = wk.iso2631(a, DT)
    assert d["mtvv_aw_ratio"] > wk.MTVV_RATIO_LIMIT
    assert d["vdv_aw_ratio"] > wk.VDV_RATIO_LIMIT
    assert d["crest_factor"] > wk.CREST_FACTOR_LIMIT
    s = wk.iso2631(_sine(4.0, 1.0, T)[1], DT)
    assert s["mtvv_aw_ratio"] < wk.MTVV_RATIO_LIMIT
    assert s["vdv_aw_ratio"] < wk.VDV_RATIO_LIMIT
    assert s["crest_factor"] < 2.0
    # the weighted sine: VDV / (a_w T^1/4) = (3/8)^1/4 / (1/sqrt 2) = 1.107 (to the start)
    assert s["vdv_aw_ratio"] == pytest.approx((3 / 8) ** 0.25 * np.sqrt(2), rel=2e-2)


def test_no_vibration_gives_no_ratios():
    d = wk.iso2631(np.zeros(2000), DT)
    assert d["aw_rms_mps2"] == 0 and d["crest_factor"] is None and d["mtvv_aw_ratio"] is None
    assert d["vdv_mps175"] == 0
    assert "no vibration" in wk.format_iso2631(d)


def test_bump_keys_in_simulate_json_and_text():
    """simulate on the bump: the keys equal iso2631 of the record; one bump in 10 s of
    decay, so a_w understates it: MTVV / a_w and VDV / (a_w T^1/4) above their limits
    (the crest factor, measured 5.3 here, stays below 9: the ratios are what flag it)."""
    from can_hil.commands.simulate import format_summary
    from can_hil.model.scenario import load
    from can_hil.sim.metrics import run_summary
    from can_hil.sim.simulate import simulate

    sc = load("bump")
    res = simulate(sc, None)
    d = run_summary(sc, "passive", res)
    ref = wk.iso2631(res.accel, sc.step_s)
    for k, v in ref.items():
        assert d[k] == pytest.approx(v, rel=1e-12), k
    assert d["mtvv_aw_ratio"] > wk.MTVV_RATIO_LIMIT
    assert d["vdv_aw_ratio"] > wk.VDV_RATIO_LIMIT
    assert d["crest_factor"] == pytest.approx(
        np.max(np.abs(wk.aw_filter(res.accel, sc.step_s))) / d["aw_rms_mps2"], rel=1e-12
    )
    txt = format_summary(d)
    assert "MTVV" in txt and "m/s^1.75" in txt and "crest factor" in txt


def test_full_vehicle_heave_keys():
    from dataclasses import replace
    from pathlib import Path

    from can_hil.model.scenario import load
    from can_hil.sim.vehicle import simulate_vehicle
    from can_hil.sim.vehicle_metrics import format_vehicle, vehicle_summary

    root = Path(__file__).resolve().parents[1]
    sc = replace(load(str(root / "scenarios" / "vehicle-bump-both.toml")), duration_s=3.0)
    res = simulate_vehicle(sc, None)
    d = vehicle_summary(sc, res)
    ref = wk.iso2631(res.acc[:, 0], sc.step_s)
    for k, v in ref.items():
        assert d[k] == pytest.approx(v, rel=1e-12), k
    assert "MTVV" in format_vehicle(d)


@pytest.mark.parametrize("chunk", [1, 333, 1000, 2500])
def test_batch_carries_the_mtvv_window_across_chunks(chunk):
    """The batched simulator's running window (a ring of W = 1 s of sums) gives the single
    run's MTVV and VDV for chunks shorter than, equal to and longer than the window."""
    from dataclasses import replace

    from can_hil.model.scenario import load
    from can_hil.sim.batch import simulate_batch
    from can_hil.sim.simulate import simulate

    scs = [replace(load("bump"), duration_s=4.0, seed=s) for s in (0, 1)]
    scs[1] = scs[1].with_speed(50.0)
    rows = simulate_batch(scs, None, chunk=chunk).summaries()
    for sc, row in zip(scs, rows, strict=True):
        ref = wk.iso2631(simulate(sc, None).accel, sc.step_s)
        for k, v in ref.items():
            assert row[k] == pytest.approx(v, rel=1e-9), (k, chunk)
