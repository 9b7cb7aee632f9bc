"""The full-vehicle plant (model/vehicle.py) and its closed loop (sim/vehicle.py)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from can_hil.cli import main
from can_hil.control import controller as ctl
from can_hil.errors import InputError
from can_hil.model import scenario as scn
from can_hil.model.plant import G
from can_hil.model.road import Bump, ISO8608Road, SineRoad
from can_hil.model.tracks import Tracks
from can_hil.model.vehicle import (
    NQ,
    Actuator,
    Suspension,
    Vehicle,
    arrays,
    corner_seeds,
    energy,
    preset,
    rk4_step,
)
from can_hil.model.vehicle_setup import VehicleSetup, parse_vehicle, with_options
from can_hil.sim.simulate import simulate
from can_hil.sim.vehicle import simulate_vehicle

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class FlatRoad:
    """zr = 0 everywhere (for equilibrium and energy checks)."""

    speed_kmh: float = 30.0

    def zr(self, t):
        return np.zeros(np.shape(t))

    def w(self, t):
        return np.zeros(np.shape(t))

    def describe(self) -> str:
        return "flat"


def _setup(p: Vehicle, **kw) -> VehicleSetup:
    return VehicleSetup(model="full", params=p, **kw)


# 1. the quarter-car limit ---------------------------------------------------------------


@pytest.mark.parametrize("controller", ["passive", "comfort"])
def test_quarter_car_limit(controller):
    """Linear, identical corners, one road under all wheels at once, a body that only
    heaves: every corner is sim/simulate.py's quarter car (Table 1)."""
    sc = scn.load("bump")
    c = ctl.load(controller)
    p = Vehicle.from_quarter_car(sc.plant)
    r = simulate_vehicle(sc, c, _setup(p), seeds=[sc.seed] * 4, identical_road=True)
    q = simulate(sc, c)
    assert np.max(np.abs(r.acc[:, 1:])) <= 1e-12  # no pitch, no roll (rounding only)
    for j in range(4):
        for mine, ref in (
            (r.corner_acc[:, j], q.accel),
            (r.deflection[:, j], q.deflection),
            (r.tyre_load[:, j], q.tyre_load),
            (r.uf[:, j], q.uf),
        ):
            scale = max(np.max(np.abs(ref)), 1e-9)
            # the quarter car holds the road rate linear over a step, RK4 evaluates it exactly:
            # measured 9e-6 relative at 1 ms
            assert np.max(np.abs(mine - ref)) <= 5e-5 * scale
        assert r.transmitted[j] == q.transmitted
        assert r.sampled[j] == q.sampled
    assert abs(r.acc[:, 0].std() - q.accel.std()) <= 5e-5 * q.accel.std()


def test_one_axle_isolated_with_the_wheelbase_delay():
    """With Iy = M a b (here a = b) front and rear axles decouple: with the rear wheels
    delayed by L / V the front corners are still the quarter car, the rear ones the quarter
    car L / V later.  One corner alone cannot be isolated: the rigid body has 3 DOF for 4
    corners.  With another pitch inertia the front corner is no longer the quarter car."""
    sc = scn.load("bump")
    p = Vehicle.from_quarter_car(sc.plant)
    q = simulate(sc, None).accel
    r = simulate_vehicle(sc, None, _setup(p))
    lag = round(p.wheelbase / (sc.road.speed_kmh / 3.6) / sc.step_s)  # 3 m at 30 km/h: 360
    scale = np.max(np.abs(q))
    assert np.max(np.abs(r.acc[:, 1])) > 0.1  # the body pitches
    assert np.max(np.abs(r.corner_acc[:, 0] - q)) <= 5e-5 * scale
    assert np.max(np.abs(r.corner_acc[lag:, 3] - q[:-lag])) <= 5e-5 * scale
    other = simulate_vehicle(sc, None, _setup(replace(p, Iy=0.5 * p.Iy)))
    assert np.max(np.abs(other.corner_acc[:, 0] - q)) > 0.05 * scale


# 2. static equilibrium ------------------------------------------------------------------


def test_static_equilibrium_no_drift_and_weight():
    sc = replace(scn.load("bump"), road=FlatRoad())
    p = Vehicle()  # every nonlinearity on, lift-off on, 3000 N limit
    r = simulate_vehicle(sc, None, _setup(p))
    assert np.max(np.abs(r.s)) <= 1e-12
    total = (p.m + 2 * p.front.mu + 2 * p.rear.mu) * G
    assert np.allclose(r.tyre_force.sum(1), total, rtol=1e-12)
    P = arrays(p)
    # static tyre loads balance the pitch and roll moments about the CG
    assert abs(P.x @ (P.F0 - P.mu * G)) <= 1e-9 * total
    assert abs(P.T[:, 2] @ (P.F0 - P.mu * G)) <= 1e-9 * total


# 3. energy -------------------------------------------------------------------------------


def _free_run(p: Vehicle, steps: int, dt: float = 1e-3) -> np.ndarray:
    P = arrays(p)
    s = np.zeros(2 * NQ)
    s[:3] = [0.02, 0.01, -0.015]  # 2 cm heave, 10 mrad pitch, 15 mrad roll
    s[3:NQ] = [0.0, 0.003, -0.002, 0.001]
    z4 = np.zeros(4)
    road = (z4, z4)
    e = np.empty(steps + 1)
    e[0] = energy(P, s)
    for k in range(steps):
        s = rk4_step(P, s, z4, dt, road, road, road)
        e[k + 1] = energy(P, s)
    return e


def test_energy_conserved_without_damping():
    s0 = Suspension(c_rebound=0.0, c_compression=0.0, ct=0.0)  # cubic spring kept
    p = replace(Vehicle(), front=s0, rear=s0, liftoff=False)
    e = _free_run(p, 10_000)
    drift = np.max(np.abs(e - e[0])) / e[0]
    assert drift < 5e-6  # measured 7.9e-7 over 10 s at 1 ms (RK4 loses a little energy)


def test_energy_decreases_with_damping():
    e = _free_run(Vehicle(), 3000)
    assert np.all(np.diff(e) < 0)
    assert e[-1] < 0.01 * e[0]


# 4. step convergence ----------------------------------------------------------------------


def test_step_convergence_fourth_order():
    """Smooth case (cubic spring, symmetric damping, no stop or lift-off reached, passive,
    sine road): errors against a 0.25 ms run shrink ~16x per halving (RK4)."""
    s0 = replace(Suspension(), c_compression=1000.0, c_rebound=1000.0)
    p = replace(Vehicle(), front=s0, rear=replace(s0, ks=40000.0))
    sc = replace(scn.load("bump"), road=SineRoad(0.02, 5.0, 30.0), duration_s=2.0)
    vs = _setup(p)
    ref = simulate_vehicle(sc, None, vs, dt=0.25e-3).s
    errs = []
    for m in (16, 8, 4):  # dt = 4, 2, 1 ms
        s = simulate_vehicle(sc, None, vs, dt=m * 0.25e-3).s
        errs.append(np.max(np.abs(s - ref[::m])))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(12 < r < 20 for r in ratios), (errs, ratios)  # measured 16.1, 16.1


# 5. lift-off ------------------------------------------------------------------------------


def test_large_bump_lifts_a_wheel():
    sc = replace(scn.load("bump"), road=Bump(0.15, 2.0, 60.0), duration_s=3.0)
    r = simulate_vehicle(sc, None, _setup(Vehicle()))
    ft = r.tyre_force
    assert np.all(ft >= 0.0)
    zero = ft[:, 0] == 0.0
    assert zero.sum() >= 20  # at least 20 ms airborne (front left)
    # the clip is what keeps it >= 0: the tyre that can pull goes negative on the same road
    lin = simulate_vehicle(sc, None, _setup(replace(Vehicle(), liftoff=False)))
    assert lin.tyre_force.min() < -1000.0


# 6. saturation and lag --------------------------------------------------------------------


def test_actuator_lag_time_constant_and_saturation():
    dt, fc = 1e-3, 8.0
    act = Actuator(replace(Vehicle(), lag_hz=fc, force_limit=3000.0), dt)
    u = np.full(4, 1000.0)
    f = np.array([act.apply(u, np.ones(4))[0] for _ in range(200)])
    # step-mean of the lag: f[k] = u (1 - beta e^{-k dt / tau}); fit tau from the log
    k = np.arange(200)
    slope = np.polyfit(k * dt, np.log(1000.0 - f), 1)[0]
    assert abs(-1.0 / slope - 1.0 / (2 * math.pi * fc)) < 1e-3 / (2 * math.pi * fc)
    t63 = np.interp(0.632 * 1000.0, f, (k + 0.5) * dt)  # mean over step k sits near (k + 1/2) dt
    assert abs(t63 - 1.0 / (2 * math.pi * fc)) < 1.5e-3
    act2 = Actuator(replace(Vehicle(), force_limit=3000.0), dt)
    out = act2.apply(np.array([5000.0, -8000.0, 2000.0, 4000.0]), np.array([1.0, 1.0, 1.0, 0.5]))
    assert np.array_equal(out, [3000.0, -3000.0, 2000.0, 2000.0])


def test_saturation_in_the_closed_loop():
    """The comfort controller (designed on Table 1) on the soft Chen-Guo car demands more
    than the limit; the applied force never exceeds it."""
    sc = replace(scn.load("bump"), duration_s=3.0)
    r = simulate_vehicle(sc, ctl.load("comfort"), _setup(Vehicle()))
    assert np.max(np.abs(r.uf)) <= 3000.0
    assert np.max(np.abs(r.u)) > 3000.0


# 7. bad parameters ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Vehicle(m=-1.0), "m"),
        (lambda: Vehicle(Iy=float("nan")), "Iy"),
        (lambda: Vehicle(force_limit=0.0), "force_limit"),
        (lambda: Vehicle(lag_hz=-5.0), "lag_hz"),
        (lambda: Suspension(ks=float("inf")), "ks"),
        (lambda: Suspension(c_rebound=-1.0), "c_rebound"),
        (lambda: Suspension(mu="heavy"), "mu"),
        (lambda: parse_vehicle({"model": "full", "mass": 3}, "x.toml"), "mass"),
        (lambda: parse_vehicle({"front": {"kss": 1.0}}, "x.toml"), "kss"),
        (lambda: parse_vehicle({"faults": {"FX": "paper"}}, "x.toml"), "faults"),
        (lambda: parse_vehicle({"faults": {"FL": "sin:1,2"}}, "x.toml"), "faults.FL"),
        (lambda: parse_vehicle({"tracks": "right"}, "x.toml"), "tracks"),
        (lambda: parse_vehicle({"rear": {"kt": 0}}, "x.toml"), "kt"),
        (lambda: preset("sports"), "preset"),
    ],
)
def test_bad_parameters_refused(make, field):
    with pytest.raises(InputError) as e:
        make()
    msg = str(e.value)
    assert field in msg and "\n" not in msg


def test_cli_bad_vehicle_exit_2_one_line(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('name = "bad"\n[road]\ntype = "bump"\n[vehicle]\nmodel = "full"\nm = -5.0\n')
    assert main(["simulate", "--scenario", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "vehicle parameter m" in err
    assert main(["simulate", "--vehicle", "full", "--lag-hz", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "lag_hz" in err


QUARTER_SCENARIO = 'name = "q"\nduration_s = 0.5\n[road]\ntype = "bump"\n[vehicle]\n'


@pytest.mark.parametrize(
    "table, keys, how, applied",
    [
        (
            'model = "quarter"\nforce_limit_n = 10\n',
            "force_limit_n: only the full vehicle uses this key",
            'model = "quarter"',
            lambda vs: vs.params.force_limit == 10.0,
        ),
        (
            'tracks = "left"\nlag_hz = 20.0\npreset = "paper-corners"\n[vehicle.faults]\n'
            'FL = "0.5"\n',
            "faults, lag_hz, preset, tracks: only the full vehicle uses these keys",
            "no model key: quarter",
            lambda vs: (
                (vs.tracks, vs.params.lag_hz, vs.preset, vs.faults)
                == ("left", 20.0, "paper-corners", {"FL": "0.5"})
            ),
        ),
    ],
)
def test_quarter_car_refuses_full_vehicle_keys(tmp_path, capsys, table, keys, how, applied):
    """The quarter car reads none of [vehicle]'s keys but model: refused at load, one line,
    exit 2 (was: run without them, e.g. force_limit_n = 10 gave 478.7 N)."""
    f = tmp_path / "q.toml"
    f.write_text(QUARTER_SCENARIO + table)
    with pytest.raises(InputError, match="need"):
        scn.load(str(f))
    for cmd in (["simulate", "--controller", "paper"], ["report"], ["run"]):
        assert main([cmd[0], "--scenario", str(f), *cmd[1:]]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"can-hil: error: {f}: [vehicle] "), err
        assert keys in err[0] and f"the quarter car ({how}) would ignore" in err[0]
        assert 'model = "full"' in err[0]
    # the same keys with model = "full" load and apply
    f.write_text(QUARTER_SCENARIO + 'model = "full"\n' + table.replace('model = "quarter"\n', ""))
    vs = scn.load(str(f)).vehicle
    assert vs is not None and vs.model == "full" and applied(vs)
    assert main(["simulate", "--scenario", str(f), "--controller", "paper", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["vehicle"] == "full" and d["max_actuator_force_n"] <= vs.params.force_limit
    f.write_text(QUARTER_SCENARIO + 'model = "quarter"\n')  # model alone: the quarter car
    assert scn.load(str(f)).vehicle.model == "quarter"


def test_quarter_car_refuses_full_vehicle_options(capsys):
    for argv, flags in (
        (
            ["simulate", "--force-limit-n", "10"],
            "--force-limit-n: only the full vehicle uses this option",
        ),
        (
            ["run", "--vehicle", "quarter", "--tracks", "left", "--lag-hz", "3"],
            "--tracks, --lag-hz: only the full vehicle uses these options",
        ),
        (
            [
                "simulate",
                "--scenario",
                str(ROOT / "scenarios/vehicle-bump-both.toml"),
                "--vehicle",
                "quarter",
                "--vehicle-preset",
                "paper-corners",
            ],
            "--vehicle-preset:",
        ),
        (["ecu", "rig", "--force-limit-n", "10"], "--force-limit-n:"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flags in err[0], err
        assert "the quarter car would ignore" in err[0] and "--vehicle full" in err[0]
    vs = with_options(None, "full", 10.0, 3.0, "left", "paper-corners")  # --vehicle full
    assert (vs.params.force_limit, vs.params.lag_hz, vs.tracks) == (10.0, 3.0, "left")


# roads, scenarios, CLI ---------------------------------------------------------------------


def test_tracks_wheelbase_delay_and_one_track():
    road = Bump(0.06, 5.0, 36.0)  # 10 m/s
    t = np.arange(0, 2, 1e-3)
    z, _ = Tracks(road, "both", wheelbase=3.0).wheels(t)
    k = 300  # 3 m at 10 m/s = 0.3 s
    assert np.allclose(z[k:, 2], z[:-k, 0], atol=1e-12)
    assert np.array_equal(z[:, 0], z[:, 1])
    zl, _ = Tracks(road, "left", wheelbase=3.0).wheels(t)
    assert np.max(zl[:, [1, 3]]) == 0.0 and np.max(zl[:, 0]) == pytest.approx(0.06)


def test_iso_coherence_model():
    road = ISO8608Road("A", 40.0, seed=3)
    t = np.arange(0, 60, 5e-3)
    same, _ = Tracks(road, "both", kappa=0.0).wheels(t)  # gamma = 1: identical tracks
    assert np.allclose(same[:, 1], same[:, 0], atol=1e-12)
    assert np.allclose(same[:, 0], road.zr(t), atol=1e-15)  # left = the quarter car's road
    indep, _ = Tracks(road, "both", kappa=1e4).wheels(t)  # gamma ~ 0: independent
    dflt, _ = Tracks(road, "both").wheels(t)
    r_ind = np.corrcoef(indep[:, 0], indep[:, 1])[0, 1]
    r_def = np.corrcoef(dflt[:, 0], dflt[:, 1])[0, 1]
    assert abs(r_ind) < 0.3 < r_def < 0.99
    # same ISO PSD level on the right as on the left (same amplitudes, in expectation)
    assert 0.5 < indep[:, 1].std() / indep[:, 0].std() < 2.0


def test_vehicle_scenarios_load_and_roll():
    for f in sorted((ROOT / "scenarios").glob("vehicle-*.toml")):
        sc = scn.load(str(f))
        assert sc.vehicle is not None and sc.vehicle.model == "full"
    left = replace(scn.load(str(ROOT / "scenarios/vehicle-bump-left.toml")), duration_s=2.0)
    both = replace(scn.load(str(ROOT / "scenarios/vehicle-bump-both.toml")), duration_s=2.0)
    r_l, r_b = simulate_vehicle(left, None), simulate_vehicle(both, None)
    assert np.max(np.abs(r_l.acc[:, 2])) > 0.5  # rad/s^2: the one-track bump rolls
    assert np.max(np.abs(r_b.acc[:, 2])) <= 1e-12
    fail = scn.load(str(ROOT / "scenarios/vehicle-bump-corner-failure.toml"))
    assert fail.vehicle.preset == "chen-guo" and fail.vehicle.params.lag_hz == 20.0
    pc = parse_vehicle(
        {"model": "full", "preset": "paper-corners", "m": 1400.0, "rear": {"mu": 70.0}}, "x"
    )
    assert pc.preset == "paper-corners" and pc.params.m == 1400.0
    assert pc.params.rear.mu == 70.0 and pc.params.rear.ks == 153000.0
    specs = fail.vehicle.fault_specs(fail.fault_spec)
    assert specs[0] == "steps:0.3=0.0" and specs[1:] == ["paper"] * 3


FAILURE = str(ROOT / "scenarios/vehicle-bump-corner-failure.toml")


def test_vehicle_preset_is_a_base_under_the_scenario_keys(capsys):
    """--vehicle-preset replaces the base set only: the scenario's keys stay on top of it,
    --force-limit-n/--lag-hz on top of both (was: the preset replaced them all, so the
    corner-failure scenario's lag_hz = 20 ran with no lag)."""
    pc = preset("paper-corners")
    vs = with_options(scn.load(FAILURE).vehicle, preset_name="paper-corners")
    assert vs.params == replace(pc, lag_hz=20.0, force_limit=3000.0)
    d = vs.describe()
    assert (d["vehicle_preset"], d["vehicle_preset_from"]) == ("paper-corners", "--vehicle-preset")
    assert d["vehicle_overrides"] == {"force_limit_n": 3000.0, "lag_hz": 20.0}
    # behaviour, through the CLI: 0.5 s; the lag is in force (no-lag run: 417.9 N max force)
    argv = ["simulate", "--scenario", FAILURE, "--controller", "paper", "--duration", "0.5"]
    argv += ["--vehicle-preset", "paper-corners", "--json"]
    runs = {}
    for extra in ([], ["--lag-hz", "inf"]):
        assert main([*argv, *extra]) == 0
        runs[bool(extra)] = json.loads(capsys.readouterr().out)
    lag, nolag = runs[False], runs[True]
    assert lag["lag_hz"] == 20.0 and lag["vehicle_overrides"]["lag_hz"] == 20.0
    assert nolag["lag_hz"] is None and "lag_hz" not in nolag["vehicle_overrides"]
    assert nolag["vehicle_options"] == {"lag_hz": None}  # inf in JSON: null
    assert abs(lag["max_actuator_force_n"] - nolag["max_actuator_force_n"]) > 10.0
    assert main(argv[:-1]) == 0  # the text head states the set
    head = capsys.readouterr().out.splitlines()[0]
    assert "paper-corners (--vehicle-preset) + scenario force_limit_n 3000, lag_hz 20" in head


def test_vehicle_preset_keeps_scenario_keys_and_flags_win():
    table = {
        "model": "full", "force_limit_n": 500.0, "lag_hz": 8.0, "m": 1400.0,
        "liftoff": False, "front": {"ks": 90000.0},
    }  # fmt: skip
    vs = parse_vehicle(table, "x")
    assert vs.preset_from == "default" and vs.params.force_limit == 500.0
    for name in ("paper-corners", "chen-guo"):
        p = with_options(vs, preset_name=name).params
        base = preset(name)
        front = replace(base.front, ks=90000.0)
        assert p == replace(base, force_limit=500.0, lag_hz=8.0, m=1400.0, liftoff=False,
                            front=front)  # fmt: skip
    # a flag beats the scenario key, whichever order the options arrive in
    for vs2 in (
        with_options(vs, force_limit=200.0, preset_name="paper-corners"),
        with_options(with_options(vs, force_limit=200.0), preset_name="paper-corners"),
    ):
        assert (vs2.params.force_limit, vs2.params.lag_hz, vs2.params.m) == (200.0, 8.0, 1400.0)
        assert vs2.params.front.ks == 90000.0 and vs2.params.rear == preset("paper-corners").rear
        d = vs2.describe()
        assert d["force_limit_n"] == 200.0 and d["vehicle_options"] == {"force_limit_n": 200.0}
        assert d["vehicle_overrides"] == {
            "lag_hz": 8.0, "m": 1400.0, "liftoff": False, "front.ks": 90000.0,
        }  # fmt: skip
    # the table's own preset is the base when no flag replaces it
    own = parse_vehicle({"model": "full", "preset": "paper-corners", "lag_hz": 8.0}, "x")
    assert own.preset_from == "scenario"
    assert own.params == replace(preset("paper-corners"), lag_hz=8.0)
    assert with_options(own, preset_name="chen-guo").params == replace(Vehicle(), lag_hz=8.0)


def test_run_refuses_what_the_full_vehicle_emulator_does_not_do(capsys):
    """Refused before any process or namespace starts: one line, exit 2."""
    f = str(ROOT / "scenarios/vehicle-bump-both.toml")
    for extra, why in (
        (["--inject", "kill-sensor@1"], "--inject is for the quarter car"),
        (["--secoc", "--secoc-test-key"], "--secoc is for the quarter car"),
        (["--actuator-ecus", "three"], "--actuator-ecus must be one of"),
    ):
        assert main(["run", "--scenario", f, "--controller", "paper", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("can-hil: error:") and why in err[-1], err
        assert len([e for e in err if e.startswith("can-hil: error")]) == 1


def test_one_corner_abrupt_failure():
    """FL fails (rho 1 -> 0) at 0.3 s: from then on it applies no force, the other corners
    keep theirs; before it, FL is healthy (rho 1)."""
    sc = replace(scn.load(str(ROOT / "scenarios/vehicle-bump-corner-failure.toml")), duration_s=1.5)
    r = simulate_vehicle(sc, ctl.load("paper"))
    k = 300  # 0.3 s at 1 ms
    assert np.all(r.rho[:k, 0] == 1.0) and np.all(r.rho[k:, 0] == 0.0)
    assert np.all(r.uf[k:, 0] == 0.0) and np.max(np.abs(r.u[k:, 0])) > 10.0
    assert np.max(np.abs(r.uf[:k, 0])) > 1.0
    assert all(np.max(np.abs(r.uf[k:, j])) > 10.0 for j in (1, 2, 3))


def test_corner_seeds_derived_and_distinct():
    s = corner_seeds(0)
    assert len(set(s)) == 4 and s == corner_seeds(0) and s != corner_seeds(1)


def test_cli_full_vehicle_json(capsys):
    argv = ["simulate", "--vehicle", "full", "--duration", "1", "--json"]
    assert main([*argv, "--controller", "paper"]) == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("rms_accel_mps2", "pitch_rms_radps2", "pitch_max_radps2", "roll_rms_radps2",
              "heave_rms_mps2", "heave_max_mps2", "transmitted", "seed", "scenario"):  # fmt: skip
        assert k in d
    assert set(d["corners"]) == {"FL", "FR", "RL", "RR"}
    fl = d["corners"]["FL"]
    for k in ("max_commanded_force_n", "max_applied_force_n", "max_normalized_tyre_load",
              "max_suspension_deflection_m", "transmitted", "delay_seed"):  # fmt: skip
        assert k in fl
    assert d["transmitted"] == sum(v["transmitted"] for v in d["corners"].values())
    assert main(["simulate", "--duration", "1", "--json"]) == 0  # quarter car: unchanged keys
    q = json.loads(capsys.readouterr().out)
    assert "corners" not in q and "pitch_rms_radps2" not in q
