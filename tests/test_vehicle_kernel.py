"""The compiled 1 kHz steps against their numpy reference (same numbers to rounding).

model/vehicle_kernel.py against model/vehicle.py (Actuator.apply, derivative,
rk4_step); DofcRuntime.step against DofcRuntime.step_blend; and the whole
offline full car, simulate_vehicle(compiled=True) against compiled=False (the
numpy path of every step), metrics and time series.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from can_hil.control import controller as ctl
from can_hil.control.dofc import discretize
from can_hil.control.runtime import DofcRuntime
from can_hil.errors import DivergenceError
from can_hil.jit import ENABLED
from can_hil.model import scenario as scn
from can_hil.model.tracks import Tracks
from can_hil.model.vehicle import NQ, Actuator, Vehicle, arrays, derivative, preset, rk4_step
from can_hil.model.vehicle_kernel import VehicleKernel
from can_hil.model.vehicle_setup import VehicleSetup
from can_hil.sim.vehicle import simulate_vehicle
from can_hil.sim.vehicle_metrics import vehicle_summary

ROOT = Path(__file__).resolve().parents[1]
REL = 1e-9
SERIES = ("s", "acc", "corner_acc", "deflection", "tyre_force", "tyre_load", "u", "uf", "rho")


def close(a, b, rel: float = REL) -> bool:
    """|a - b| <= rel max|b| elementwise over the whole series (exact where b is 0)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= rel * np.max(np.abs(b))))


def metrics_close(a, b, path: str = "") -> None:
    if isinstance(b, dict):
        assert a.keys() == b.keys(), path
        for k in b:
            metrics_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(b, float):
        assert a == pytest.approx(b, rel=REL, abs=1e-300), path
    elif isinstance(b, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            metrics_close(x, y, f"{path}[{i}]")
    else:
        assert a == b, path


def test_numba_is_there():
    """numba is a dependency: without it the kernels run at interpreter speed."""
    assert ENABLED


@pytest.mark.parametrize(
    "name,controller,duration",
    [
        ("vehicle-bump-both.toml", "paper", None),
        ("vehicle-bump-both.toml", None, 3.0),
        ("vehicle-bump-corner-failure.toml", "paper", 3.0),
        ("vehicle-bump-canbus.toml", "paper", 3.0),
        ("vehicle-random-class-a-40kmh.toml", "paper", 2.0),
    ],
)
def test_offline_full_car_compiled_equals_numpy(name, controller, duration):
    sc = scn.load(str(ROOT / "scenarios" / name))
    if duration is not None:
        sc = replace(sc, duration_s=duration)
    c = None if controller is None else ctl.load(controller)
    fast = simulate_vehicle(sc, c)
    ref = simulate_vehicle(sc, c, compiled=False)
    for f in SERIES:
        assert close(getattr(fast, f), getattr(ref, f)), f
    assert np.array_equal(fast.sampled, ref.sampled)
    assert np.array_equal(fast.transmitted, ref.transmitted)
    assert fast.missing_history == ref.missing_history
    metrics_close(vehicle_summary(sc, fast), vehicle_summary(sc, ref))
    if c is not None:
        assert fast.transmitted.sum() > 0 and np.max(np.abs(fast.u)) > 0  # a loop that acts


def _vehicles() -> list[Vehicle]:
    base = Vehicle()
    return [
        base,  # stops, cubic spring, asymmetric damper, lift-off, saturation
        base.linear(),  # symmetric, no stops, tyres that pull, no saturation
        replace(base, lag_hz=8.0, force_limit=800.0),
        preset("paper-corners"),  # tyre damping
    ]


@pytest.mark.parametrize("p", _vehicles(), ids=["default", "linear", "lag", "paper-corners"])
def test_kernel_step_equals_numpy_step(p):
    """Random states large enough to reach the stops and lift a wheel, rough road and
    forces: the kernel's actuator, outputs and RK4 step are the numpy ones."""
    rng = np.random.default_rng(7)
    P = arrays(p)
    dt, n = 1e-3, 300
    scale = np.r_[0.08, 0.05, 0.05, 0.05 * np.ones(4), 0.8, 0.5, 0.5, 2.0 * np.ones(4)]
    S = rng.normal(size=(n + 1, 2 * NQ)) * scale
    U = rng.normal(size=(n, 4)) * 2000.0
    RHO = rng.uniform(0.0, 1.2, size=(n, 4))
    ZR = rng.normal(size=(2 * n + 1, 4)) * 0.05
    W = rng.normal(size=(2 * n + 1, 4)) * 1.0
    out = {k: np.zeros((n, 4)) for k in ("uf", "cacc", "ft", "defl")}
    acc = np.zeros((n, 3))
    kern = VehicleKernel(p, P, dt)
    act = Actuator(p, dt)
    lifted = 0
    for k in range(n):
        S_k = S.copy()
        kern.step(k, S_k, U, RHO, ZR, W, out["uf"], out["cacc"], out["ft"], acc, out["defl"])
        uf = act.apply(U[k], RHO[k])
        r0, rm, r1 = ((ZR[2 * k + i], W[2 * k + i]) for i in range(3))
        k1, cacc, ft = derivative(P, S[k], uf, *r0)
        nxt = rk4_step(P, S[k], uf, dt, r0, rm, r1, k1=k1)
        assert close(out["uf"][k], uf, 1e-15)
        assert close(out["cacc"][k], cacc, 1e-13)
        assert close(out["ft"][k], ft, 1e-13)
        assert close(acc[k], k1[NQ : NQ + 3], 1e-13)
        assert close(out["defl"][k], P.T @ S[k, :3] - S[k, 3:NQ], 1e-13)
        assert close(S_k[k + 1], nxt, 1e-13)
        assert np.array_equal(S_k[: k + 1], S[: k + 1])  # only row k + 1 is written
        lifted += int(np.sum(ft == 0.0))
    if p.liftoff:
        assert lifted > 0  # the clip at zero was exercised


def test_kernel_reports_divergence():
    p = Vehicle()
    kern = VehicleKernel(p, arrays(p), 1e-3, limit=1.0)
    S = np.zeros((2, 2 * NQ))
    z = np.zeros((3, 4))

    def step() -> bool:
        return kern.step(0, S, np.zeros((1, 4)), np.ones((1, 4)), z, z, *(np.zeros((1, 4)),) * 3,
                         np.zeros((1, 3)), np.zeros((1, 4)))  # fmt: skip

    assert step()  # at rest: stays at rest
    S[0, 7] = 1.5  # heave rate beyond the limit
    assert not step()
    S[0, 7] = np.nan
    assert not step()


def test_divergence_error_on_the_compiled_path():
    """A run that blows up still ends in the one-line DivergenceError, both paths."""
    sc = replace(scn.load(str(ROOT / "scenarios/vehicle-bump-both.toml")), duration_s=0.05)
    setup = VehicleSetup(model="full")
    x0 = np.zeros(2 * NQ)
    x0[7] = 2e6  # a heave rate that passes DIVERGED within a step
    for compiled in (True, False):
        with pytest.raises(DivergenceError, match="diverged"):
            simulate_vehicle(sc, None, setup, x0=x0, compiled=compiled)


def _one_vertex(c: ctl.Controller) -> ctl.Controller:
    return replace(c, vertices=c.vertices[:1])


@pytest.mark.parametrize("which", ["paper", "one-vertex", "swapped"])
def test_dofc_step_equals_blend(which):
    """Deliveries, a lost history (a long gap), a safe-state episode, rho across and
    beyond its range: the compiled step commands the numpy step's force."""
    c = ctl.load("paper")
    if which == "one-vertex":
        c = _one_vertex(c)
    elif which == "swapped":
        c = replace(c, vertices=c.vertices[::-1])
    dd = discretize(c, 1e-3)
    a, b = DofcRuntime(dd, history=8), DofcRuntime(dd, history=8)
    rng = np.random.default_rng(3)
    sps = a.sps
    n = 3000
    rho = np.clip(0.7 + 0.6 * np.sin(np.arange(n) * 0.01), -0.2, 1.6)
    ua, ub = np.zeros(n), np.zeros(n)
    peak, drift = 0.0, 0.0
    for k in range(n):
        if k % sps == 5 and not 1200 <= k < 1600:  # delivered 5 steps after sampling
            # after the gap, one packet older than the ring (8 samples): history lost
            seq = k // sps - (12 if k == 1605 else 0)
            y = rng.normal(size=2) * [2.0, 0.02]
            a.on_sample(seq, y)
            b.on_sample(seq, y)
        if k == 2000:  # (exit_safe's fresh controller forgets the count)
            assert a.missing_history == b.missing_history > 0  # the old packet's history
            a.enter_safe(), b.enter_safe()
        if k == 2300:
            a.exit_safe(), b.exit_safe()
        ua[k] = a.step(float(rho[k]))
        ub[k] = b.step_blend(float(rho[k]))
        peak = max(peak, float(np.abs(b.xt).max()))
        drift = max(drift, float(np.abs(a.xt - b.xt).max()))
    # rounding only (summation order): ~1e-12 of the peak state after 3000 steps
    assert drift <= 1e-10 * peak
    assert close(ua, ub, 1e-10)
    assert np.max(np.abs(ub)) > 0
    assert a.k == b.k == n
    assert np.all(ua[2000:2300] == 0.0) and np.any(ua[2300:] != 0.0)


def test_dofc_weights_are_controller_weights():
    c = ctl.load("paper")
    for cc in (c, replace(c, vertices=c.vertices[::-1]), _one_vertex(c)):
        rt = DofcRuntime(discretize(cc, 1e-3))
        for r in (-1.0, 0.0, 0.3, 0.55, 1.0, 1.3, math.inf):
            w = cc.weights(r)
            got = rt.weights(r)
            assert np.array_equal(np.r_[w, np.zeros(2 - w.size)], got), (cc.name, r)


@pytest.mark.parametrize("speed", [40.0, 37.0])
def test_iso_rear_wheels_from_one_synthesis(speed):
    """The two-track ISO road: with the wheelbase delay a whole number of grid steps
    (40 km/h: 558 half-steps) the rear wheels come from the front's synthesis on the
    grid extended back; they equal the direct evaluation at t - lag to rounding (and
    37 km/h, no whole number, is the direct evaluation itself)."""
    sc = scn.load(str(ROOT / "scenarios/vehicle-random-class-a-40kmh.toml"))
    road = replace(sc.road, speed_kmh=speed)
    vs = sc.vehicle
    p = vs.params
    tr = Tracks(road, vs.tracks, p.wheelbase, p.track_f, vs.coherence_kappa)
    t = np.arange(8001) * 5e-4
    z, w = tr.wheels(t)
    zl, wl, zr, wr = tr.left_right(t)
    zl2, wl2, zr2, wr2 = tr.left_right(t - tr.delay_s())
    assert close(z, np.stack([zl, zr, zl2, zr2], -1), 1e-12)
    assert close(w, np.stack([wl, wr, wl2, wr2], -1), 1e-11)
    assert np.all(z[: round(tr.delay_s() / 5e-4), 2:] == 0.0)  # the rear: flat before t = lag
    assert np.max(np.abs(z[:, 2:])) > 0


def test_subclass_with_its_own_arithmetic_keeps_it():
    """A DofcRuntime subclass that defines _law or _matvec (the firmware's exact-sum
    reference, say) runs its own arithmetic in step(), not the compiled kernel."""

    class Halved(DofcRuntime):
        def _law(self, rho):
            K, Df = self.dd.blend(rho)
            return K, 0.5 * Df

    dd = discretize(ctl.load("paper"), 1e-3)
    plain, half = DofcRuntime(dd), Halved(dd)
    y = np.array([1.0, 0.01])
    plain.on_sample(0, y)
    half.on_sample(0, y)
    u = [(plain.step(0.8), half.step(0.8)) for _ in range(40)]
    assert all(b == pytest.approx(0.5 * a, rel=1e-9, abs=1e-12) for a, b in u)
    assert any(a != 0.0 for a, _ in u)
