"""Comfort design (design/synthesis/comfort.py, `can-hil design --objective comfort`), the default
controller, and `can-hil analyze` on the certificate's scopes (docs/comfort.md)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from can_hil.cli import main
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
    rc = main(["design", "--no-refine", "--cert-method", "none", "--out", str(out), "--quiet"])
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["gamma"] is None and d["gamma_source"] == "not certified"
    assert d["certificate"]["scope"] == "not certified"


def test_comfort_design_reproduces_the_default_controller() -> None:
    """The command of controllers/README.md gives exactly the built-in 'comfort' matrices."""
    w = comfort.H2Weights(slow_sigma=0.3, slow_k=5000.0)
    c, log = comfort.design(weights=w, eps=0.375, Omega=np.diag([1.0, 3e5]))
    ref = controller.load("comfort")
    assert ref is not None and len(log["rounds"]) == 1
    for v, r in zip(c.vertices, ref.vertices, strict=True):
        for k in ("Af", "Bf", "Cf", "Df"):
            np.testing.assert_allclose(getattr(v, k), getattr(r, k), rtol=1e-9, atol=1e-12)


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
    weights give exactly its matrices; the file records the interval certificate at eps 0
    (the event-triggered versions of the same matrices are not interval-certified)."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "controllers" / "comfort-slow-r3-tt.json"
    ref = controller.load(str(path))
    assert ref is not None and ref.trigger.eps == 0.0
    assert ref.gamma is not None and abs(ref.gamma - 88.47) < 0.01
    assert "interval (common certificate" in ref.gamma_source
    w = comfort.H2Weights(r=1.0790770238977475e-06, slow_sigma=0.3, slow_k=5000.0)
    c, log = comfort.design(weights=w, eps=0.0, Omega=np.diag([1.0, 3e5]))
    assert len(log["rounds"]) == 1
    for v, r in zip(c.vertices, ref.vertices, strict=True):
        for k in ("Af", "Bf", "Cf", "Df"):
            np.testing.assert_allclose(getattr(v, k), getattr(r, k), rtol=1e-9, atol=1e-12)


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
