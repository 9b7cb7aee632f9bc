"""Plant, road and fault models against independent references."""

import numpy as np
import pytest
from scipy.signal import lsim

from can_hil.errors import InputError
from can_hil.model import fault, road
from can_hil.model.plant import QuarterCar, discretize_plant, state_space
from can_hil.model.scenario import load
from can_hil.sim.simulate import simulate


def test_passive_matches_lsim():
    sc = load("bump")
    res = simulate(sc, None)
    A, B, B1, C1, D1 = state_space(sc.plant)
    t = np.arange(res.x.shape[0]) * sc.step_s
    # lsim interpolates the input linearly between samples: the same FOH our plant uses
    _, y, x = lsim((A, B1, C1, np.zeros((2, 1))), sc.road.w(t), t)
    assert np.max(np.abs(x - res.x)) < 1e-9 * max(1.0, np.max(np.abs(x)))
    assert np.allclose(y[:-1, 0], res.accel, atol=1e-7)
    assert np.max(np.abs(res.accel)) > 1.0  # the bump really excited the car


def test_discrete_plant_zoh_force_exact():
    p = QuarterCar()
    dp = discretize_plant(p, 0.001)
    A, B, *_ = state_space(p)
    from scipy.signal import cont2discrete

    Ad, Bd, *_ = cont2discrete((A, B, np.eye(4), np.zeros((4, 1))), 0.001, method="zoh")
    assert np.allclose(dp.Phi, Ad, atol=1e-14)
    assert np.allclose(dp.Gu, Bd[:, 0], atol=1e-15)


def test_bump_profile_eq52():
    b = road.Bump(0.06, 5.0, 30.0)
    v = 30 / 3.6
    t = np.linspace(-0.1, 1.0, 2001)
    zr = b.zr(t)
    assert zr.max() == pytest.approx(0.06, rel=1e-6)
    assert np.all(zr[t > 5.0 / v] == 0) and np.all(zr[t < 0] == 0)
    # w is the analytic derivative of zr
    assert np.allclose(np.gradient(zr, t)[50:-50], b.w(t)[50:-50], atol=2e-3)


@pytest.mark.parametrize("cls", ["A", "C"])
def test_iso8608_psd_level(cls):
    r = road.ISO8608Road(cls, speed_kmh=36.0, seed=3, n_waves=800)
    v = 10.0
    t = np.arange(0, 200.0, 0.01)
    x = v * t
    z = r.zr(t)[x > 2.0]
    from scipy.signal import welch

    n, G = welch(z, fs=1 / (v * 0.01), nperseg=8192)  # n in cycle/m
    band = (n > 0.05) & (n < 0.5)
    gd_n0 = np.median(G[band] * (n[band] / 0.1) ** 2)
    assert gd_n0 == pytest.approx(road.ISO8608_GD[cls], rel=0.35)
    # fine grid: the road has content up to 28 Hz here; 0.5 s spans the 2 m fade-in (0.2 s)
    # and 0.3 s of the full road, every wave of the sum (the 3 s once used cost 6x more)
    tf = np.arange(0, 0.5, 1e-5)
    fd = np.gradient(r.zr(tf), tf)
    assert np.max(np.abs(fd - r.w(tf))[10:-10]) < 1e-3 * np.max(np.abs(fd))


def test_iso_road_seeded_and_class_checked():
    a = road.ISO8608Road("A", seed=1).zr(np.arange(0, 3, 0.01))
    b = road.ISO8608Road("A", seed=1).zr(np.arange(0, 3, 0.01))
    c = road.ISO8608Road("A", seed=2).zr(np.arange(0, 3, 0.01))
    assert np.array_equal(a, b) and not np.allclose(a, c)
    with pytest.raises(InputError):
        road.ISO8608Road("Z")


def test_fault_profiles_and_weights():
    rho = fault.sinusoid()(np.array([0.0, np.pi / 0.4]))
    assert np.allclose(rho, [0.6, 0.9])
    w = fault.vertex_weights(np.array([1.0, 0.2, 0.6]), 0.2, 1.0)
    assert np.allclose(w, [[1, 0], [0, 1], [0.5, 0.5]])
    st = fault.steps([1.0, 2.0], [0.5, 0.2])(np.array([0.5, 1.0, 1.5, 2.5]))
    assert np.allclose(st, [1.0, 0.5, 0.5, 0.2])
    for lo, hi in [(0.5, 0.2), (-0.1, 1.0), (0.2, 1.5)]:
        with pytest.raises(InputError):
            fault.check_rho_bounds(lo, hi)
    with pytest.raises(InputError):
        fault.parse_fault("sin:abc")


def test_bad_plant_and_speed_refused():
    with pytest.raises(InputError):
        QuarterCar(ms=-1)
    with pytest.raises(InputError):
        road.Bump(speed_kmh=0)
