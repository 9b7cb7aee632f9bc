"""Comfort design (design/synthesis/comfort.py, `can-hil design --objective comfort`), the default
controller, and `can-hil analyze` on the certificate's scopes (docs/comfort.md)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from can_hil.cli import main
from can_hil.commands.design import EXIT_NOT_CERTIFIED
from can_hil.control import controller
from can_hil.design.synthesis import comfort
from can_hil.model.scenario import load as load_scenario
from can_hil.sim.simulate import simulate

FAST = comfort.H2Weights(refine=False)


def test_infeasible_force_limit_is_named() -> None:
    with pytest.raises(comfort.InputError, match=r"--force-limit \(N\) binds"):
        comfort.design(weights=FAST, limits=comfort.Limits(uf_max=50.0, max_rounds=1))


def test_infeasible_travel_limit_is_named() -> None:
    # the passive bump already deflects 17.9 mm: 5 mm cannot be met by raising r
    with pytest.raises(comfort.InputError, match=r"--zmax \(m\) binds"):
        comfort.design(weights=FAST, limits=comfort.Limits(zmax=0.005, max_rounds=1))


def test_cli_reports_infeasible_limits(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        ["design", "--no-refine", "--force-limit", "20", "--max-rounds", "2", "--cert-method",
         "none", "--quiet"]
    )  # fmt: skip
    assert rc == 1
    assert "infeasible limits: --force-limit (N) binds" in capsys.readouterr().err


def test_uncertified_design_is_not_written_as_certified(tmp_path) -> None:  # noqa: ANN001
    out = tmp_path / "c.json"
    argv = ["design", "--no-refine", "--cert-method", "none", "--out", str(out), "--quiet"]
    assert main(argv) == EXIT_NOT_CERTIFIED  # a script tells it from a certified design
    assert not out.exists()  # refused: written only on request
    assert main([*argv, "--keep-uncertified"]) == EXIT_NOT_CERTIFIED
    d = json.loads(out.read_text())
    assert d["certified"] is False
    assert d["gamma"] is None and d["gamma_source"] == "not certified"
    assert d["certificate"]["scope"] == "not certified"


def test_a_delay_bound_out_of_proportion_is_warned(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["design", "--no-refine", "--cert-method", "none", "--tau-max", "10", "--quiet"])
    err = capsys.readouterr().err
    assert rc == EXIT_NOT_CERTIFIED
    assert "warning: --tau-max 10 s is 500 sampling periods" in err
    assert "not certified" in err


#: Frequencies (rad/s) of the controller comparison: 0.16 Hz to well past the wheel hop
#: (~60 rad/s), the band of the ride (ISO 2631 weighting from 0.5 Hz).  Below it the H2
#: optimum is flat: at 0.1 rad/s the r3-tt design made on another machine differs from
#: the file by 10.7 % (the default's by 1.8 %) while the bump metrics agree to 0.3 %.
W_GRID = np.logspace(0, 3, 31)
#: |H - H_ref| / |H_ref| over W_GRID, both vertices, both measurements, tau in
#: {0, tau_M}.  Another BLAS gives another SDP point and realization: measured at most
#: 1.5e-2 (default) and 2.3e-2 (r3-tt) over the grid (largest near 1 rad/s, 3e-3..1.2e-2
#: from 10 to 1000 rad/s), between the committed matrices and a design made on another
#: machine; a 10 % gain change must fail.
FR_RTOL = 0.05
#: Closed-loop bump metrics (RMS body acceleration, peak |uf|, deflection, tyre
#: load), relative: measured 5.1e-4 (default) and 2.7e-3 (r3-tt), both peak |uf|,
#: between the same designs; a 10 % larger Df moves them by 1.8-9.7 % (and 20 packets).
RIDE_RTOL = 1e-2
#: Transmitted packets on the bump: measured equal (81 of 500); the trigger may flip
#: a packet or two where e^T Omega e sits at the threshold.
TX_ATOL = 2
#: Certified gamma of a design made here against the file's, relative: the file's 88.47
#: is from the grid 6 + dense certificate, the exact scheduled-gain path gives 88.41 on
#: the same matrices (README); measured: a design made on another machine certifies at
#: 89.18 (+0.8 %; the default's at 103.35 against 103.85, -0.5 %).
GAMMA_RTOL = 0.02


def _freq_response(c: controller.Controller, tau: float) -> np.ndarray:
    """y -> u of each vertex, Df (jw - Af - Bf e^{-jw tau})^-1 Cf: (nv, len(W_GRID), ny).

    Invariant under a change of the controller's state basis (not unique)."""
    out = []
    for v in c.vertices:
        n = v.Af.shape[0]
        out.append(
            [
                (v.Df @ np.linalg.solve(1j * w * np.eye(n) - v.Af - v.Bf * np.exp(-1j * w * tau),
                                        v.Cf))[0]
                for w in W_GRID
            ]
        )  # fmt: skip
    return np.array(out)


def _ride(c: controller.Controller) -> dict[str, float]:
    r = simulate(load_scenario("bump"), c)
    return {
        "rms_accel": float(np.sqrt(np.mean(r.accel**2))),
        "max_uf": float(np.abs(r.uf).max()),
        "max_deflection": float(np.abs(r.deflection).max()),
        "max_tyre_load": float(np.abs(r.tyre_load).max()),
        "transmitted": float(r.transmitted),
    }


def _differences(c: controller.Controller, ref: controller.Controller) -> dict[str, float]:
    """What a design does, against `ref`: the largest relative frequency-response gap
    (pointwise, floored at 1e-3 of the channel's peak) and the bump metrics' gaps."""
    fr = 0.0
    for tau in (0.0, ref.network.tau_M):
        a, b = _freq_response(c, tau), _freq_response(ref, tau)
        floor = 1e-3 * np.abs(b).max(axis=1, keepdims=True)
        fr = max(fr, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), floor))))
    ra, rb = _ride(c), _ride(ref)
    d = {"freq_response": fr, "transmitted": abs(ra.pop("transmitted") - rb.pop("transmitted"))}
    d.update({k: abs(ra[k] - rb[k]) / abs(rb[k]) for k in ra})
    return d


def _failures(d: dict[str, float]) -> list[str]:
    bad = [] if d["freq_response"] <= FR_RTOL else [f"freq_response {d['freq_response']:.2e}"]
    bad += [f"transmitted {d['transmitted']:g}"] if d["transmitted"] > TX_ATOL else []
    return bad + [
        f"{k} {v:.2e}" for k, v in d.items() if k not in ("freq_response", "transmitted")
        and not v <= RIDE_RTOL
    ]  # fmt: skip


def _similar(c: controller.Controller, seed: int) -> controller.Controller:
    """The same controller in another state basis xt = T z (random, well conditioned)."""
    rng = np.random.default_rng(seed)
    n = c.vertices[0].Af.shape[0]
    T = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    Ti = np.linalg.inv(T)
    vs = tuple(
        replace(v, Af=Ti @ v.Af @ T, Bf=Ti @ v.Bf @ T, Cf=Ti @ v.Cf, Df=v.Df @ T)
        for v in c.vertices
    )
    return replace(c, vertices=vs)


def test_design_comparison_accepts_a_realization_and_refuses_a_changed_gain() -> None:
    """The comparison of the two reproduction tests below: another state basis of the same
    controller passes (to 1e-6, far inside the tolerances), a 10 % larger output gain Df
    fails both the frequency response and the bump metrics."""
    ref = controller.load("comfort")
    assert ref is not None
    same = _differences(_similar(ref, 1), ref)
    assert not _failures(same) and same["freq_response"] < 1e-6, same
    bad = replace(ref, vertices=tuple(replace(v, Df=1.1 * v.Df) for v in ref.vertices))
    fails = _failures(_differences(bad, ref))
    assert any(f.startswith("freq_response") for f in fails), fails
    assert any(f.startswith("rms_accel") for f in fails), fails


def test_comfort_design_reproduces_the_default_controller() -> None:
    """The command of controllers/README.md gives the built-in 'comfort' controller: the same
    frequency response and bump ride within the tolerances above (not the same matrices:
    the SDP's point and the state basis depend on the machine's BLAS)."""
    w = comfort.H2Weights(slow_sigma=0.3, slow_k=5000.0)
    c, log = comfort.design(weights=w, eps=0.375, Omega=np.diag([1.0, 3e5]))
    ref = controller.load("comfort")
    assert ref is not None and len(log["rounds"]) == 1
    d = _differences(c, ref)
    print("design vs built-in comfort:", {k: f"{v:.2e}" for k, v in d.items()})
    assert not _failures(d), d


def test_default_controller_is_certified_over_the_interval() -> None:
    ref = controller.load(controller.DEFAULT)
    assert controller.DEFAULT == "comfort-sampled"
    assert ref is not None and ref.gamma is not None
    assert "design.sampled_interval, scope interval [0.2, 1] (exact" in ref.gamma_source
    cert = ref.extra["certificate"]
    assert cert["method"] == "sampled-interval" and cert["dt_s"] == 0.001
    assert cert["lmi_max_eig"] < 0 and cert["dense_worst"] < 0 and cert["dense_rho"] >= 201
    # the pieces cover the whole gain range of [rho_min, rho_max], end to end
    g = [p["g_range"] for p in cert["pieces"]]
    assert g[0][0] == pytest.approx(cert["g_range"][0]) and g[-1][1] == pytest.approx(
        cert["g_range"][1]
    )
    assert all(a[1] == pytest.approx(b[0]) for a, b in zip(g, g[1:], strict=False))
    # the built-in is the committed controllers/ file, matrix for matrix
    from pathlib import Path

    f = controller.load(
        str(Path(__file__).resolve().parents[1] / "controllers" / "comfort-sampled-r4.json")
    )
    assert f is not None and f.gamma == ref.gamma
    for v, r in zip(f.vertices, ref.vertices, strict=True):
        for k in ("Af", "Bf", "Cf", "Df"):
            np.testing.assert_array_equal(getattr(v, k), getattr(r, k))
    old = controller.load("comfort")
    assert old is not None and "interval (common certificate" in old.gamma_source


@pytest.mark.parametrize("seed", range(10))
def test_default_controller_beats_passive_on_the_bump(seed: int) -> None:
    """Measured: -31.2 % mean, -30.1 % worst over delay seeds 0-9, at most 92 packets of
    500 (README); asserted, the issue's target: 30 % below passive and <= 100 packets
    (20 % of the samples), |uf| < 3000 N, deflection < 0.04 m, tyre load < 1, every seed."""
    sc = replace(load_scenario("bump"), seed=seed)
    c = controller.load(controller.DEFAULT)
    act = simulate(sc, c)
    pas = simulate(sc, None)
    rms = float(np.sqrt(np.mean(act.accel**2)))
    assert rms < 0.70 * float(np.sqrt(np.mean(pas.accel**2)))
    assert act.transmitted <= 100
    assert float(np.abs(act.uf).max()) < 3000.0
    assert float(np.abs(act.deflection).max()) < 0.04
    assert float(np.abs(act.tyre_load).max()) < 1.0


def test_analyze_refuses_a_destabilizing_controller(tmp_path, capsys) -> None:  # noqa: ANN001
    p = controller.load("paper")
    assert p is not None
    bad = replace(p, name="flipped", vertices=tuple(replace(v, Df=-20 * v.Df) for v in p.vertices))
    f = tmp_path / "bad.json"
    bad.save(f)
    assert main(["analyze", str(f), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "REFUSED (destabilizing)" in out and "unstable at rho" in out


def test_analyze_reports_vertices_only(capsys: pytest.CaptureFixture[str]) -> None:
    """eq. 51: certified at its vertices only (Jensen, grid 3): reported as such."""
    rc = main(["analyze", "paper", "--method", "jensen", "--rho-grid", "3", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "scope: vertices only" in out and "NO guarantee between them" in out


def test_time_triggered_r3_controller_is_reproduced_and_certified() -> None:
    """controllers/comfort-slow-r3-tt.json (docs/comfort.md section 5): the README command's
    weights give its frequency response and bump ride (tolerances above), and the design
    made here is interval-certified at the file's gamma within GAMMA_RTOL; the file records
    the interval certificate at eps 0 (the event-triggered versions of the same matrices
    are not interval-certified)."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "controllers" / "comfort-slow-r3-tt.json"
    ref = controller.load(str(path))
    assert ref is not None and ref.trigger.eps == 0.0
    assert ref.gamma is not None and abs(ref.gamma - 88.47) < 0.01
    assert "interval (common certificate" in ref.gamma_source
    w = comfort.H2Weights(r=1.0790770238977475e-06, slow_sigma=0.3, slow_k=5000.0)
    c, log = comfort.design(weights=w, eps=0.0, Omega=np.diag([1.0, 3e5]))
    assert len(log["rounds"]) == 1
    d = _differences(c, ref)
    print("design vs comfort-slow-r3-tt.json:", {k: f"{v:.2e}" for k, v in d.items()})
    assert not _failures(d), d
    # the design made here is certified over the interval too, at the same gamma
    from can_hil.design.certify.certificate import certify

    cert = certify(c, rho_grid=5)
    assert cert.interval_certified and cert.gamma is not None, cert.scope
    assert abs(cert.gamma - ref.gamma) <= GAMMA_RTOL * ref.gamma, (cert.gamma, ref.gamma)


def test_time_triggered_r3_controller_rides_better_than_default_on_class_a() -> None:
    """ISO 8608 class A, 40 km/h, seed 0 (README: -9.4 % mean of seeds 0-4 vs the
    default's -7.4 %): a_w below the default's on the same seed, which is below passive."""
    from pathlib import Path

    from can_hil.model.road import ISO8608Road
    from can_hil.sim.wk import aw_rms

    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(str(root / "scenarios" / "random-class-a-40kmh.toml"))
    sc = replace(sc, seed=0, road=ISO8608Road(road_class="A", speed_kmh=40.0, seed=0))
    aw = {}
    for name in ("passive", "comfort", str(root / "controllers" / "comfort-slow-r3-tt.json")):
        r = simulate(sc, controller.load(name))
        aw[name] = aw_rms(r.accel, sc.step_s)
    vals = list(aw.values())
    assert vals[2] < vals[1] < vals[0]
