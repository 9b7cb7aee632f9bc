"""The package works with only its declared dependencies.

Every module under src/ must import in the environment `make test` builds
from nothing, and the Pade model that once came from python-control must
match e^{-s tau} where it should."""

from __future__ import annotations

import importlib
import pkgutil
import re

import numpy as np
import pytest

import can_hil
from can_hil.design import pade


def _all_modules() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages(can_hil.__path__, prefix="can_hil."))


@pytest.mark.parametrize("name", _all_modules())
def test_every_module_imports(name: str) -> None:
    importlib.import_module(name)


@pytest.mark.parametrize("order", [1, 3, 6])
def test_pade_matches_exponential_at_low_frequency(order: int) -> None:
    tau = 0.05
    num, den = pade.pade_coefficients(tau, order)
    assert den[0] == 1.0
    # all-pass: |P(jw)| = 1 at every frequency
    for w in (0.1, 10.0, 1e3):
        p = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
        assert abs(abs(p) - 1.0) < 1e-12
    # phase error grows like (w tau)^(2n+1): tiny well inside the band
    w = 0.5 / tau
    p = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    err = abs(p - np.exp(-1j * w * tau))
    assert err < {1: 0.03, 3: 1e-5, 6: 1e-11}[order]


def test_pade_state_space_realizes_the_transfer_function() -> None:
    a, b, c, d = pade._pade_ss(0.05, 6)
    num, den = pade.pade_coefficients(0.05, 6)
    s = 1j * 17.0
    g = (c @ np.linalg.solve(s * np.eye(a.shape[0]) - a, b) + d).item()
    assert abs(g - np.polyval(num, s) / np.polyval(den, s)) < 1e-10
    # poles in the left half plane (the approximation is stable)
    assert np.linalg.eigvals(a).real.max() < 0


def test_pade_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError):
        pade.pade_coefficients(0.0, 6)
    with pytest.raises(ValueError):
        pade.pade_coefficients(0.05, 0)


def _version(v: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", v.split("+")[0])[:3])


def test_lock_pins_every_declared_dependency_with_hashes() -> None:
    """requirements/test.lock (what `make test` installs, `make lock` writes) pins every
    dependency of pyproject.toml and its [test] extra at a version inside the declared
    range, with sha256 hashes; pyproject.toml itself keeps ranges (no == pins)."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    meta = tomllib.loads((root / "pyproject.toml").read_text())
    declared = meta["project"]["dependencies"] + meta["project"]["optional-dependencies"]["test"]
    declared += (root / "requirements" / "build.in").read_text().split("\n")
    lock = (root / "requirements" / "test.lock").read_text()
    entries = re.split(r"\n(?=[a-z0-9])", lock)
    pins: dict[str, list[str]] = {}
    for e in entries:
        m = re.match(r"([a-z0-9][a-z0-9._-]*)==(\S+)", e)
        if m:
            assert "--hash=sha256:" in e, f"{m.group(1)} has no hash in the lock"
            pins.setdefault(m.group(1), []).append(m.group(2))
    assert len(pins) > 30
    for req in declared:
        req = req.split("#")[0].strip()
        if not req:
            continue
        assert "==" not in req, f"pyproject.toml pins {req!r}: keep a range, pin in the lock"
        name = re.match(r"[A-Za-z0-9_.-]+", req).group(0).lower().replace("_", "-")
        assert name in pins, f"{name} is declared but not in requirements/test.lock: make lock"
        low = re.search(r">=\s*([0-9.]+)", req)
        for v in pins[name]:
            assert low is None or _version(v) >= _version(low.group(1)), (name, v, req)
    build = [r.split(">")[0].strip() for r in meta["build-system"]["requires"]]
    assert all(b in pins for b in build), build
