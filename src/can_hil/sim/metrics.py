"""Performance metrics of a run (simulated or emulated), all in SI units."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from can_hil.model.plant import ZMAX

if TYPE_CHECKING:
    from can_hil.model.scenario import Scenario
    from can_hil.sim.simulate import SimResult


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def transmission_rate(transmitted: int, sampled: int) -> float | None:
    """Eq. 53; None when nothing was sampled (a passive suspension has no network)."""
    return transmitted / sampled if sampled else None


def summary(
    accel: np.ndarray,
    deflection: np.ndarray,
    tyre_load: np.ndarray,
    uf: np.ndarray,
    sampled: int,
    transmitted: int,
    dt: float | None = None,
) -> dict[str, float | int | bool | None]:
    """The keys every run reports (`can-hil simulate --json`, `summary.json`).

    dt: the record's step (s); with it, `aw_rms_mps2` = ISO 2631-1 Wk-weighted r.m.s.
    acceleration a_w (m/s^2, `sim/wk.py`, causal filter from rest over the record) and
    the additional methods of ISO 2631-1 6.3 on the same weighted signal: `crest_factor`,
    `mtvv_mps2`, `vdv_mps175`, `mtvv_aw_ratio`, `vdv_aw_ratio` (sim.wk.iso2631_values).
    """
    d = summary_values(
        rms(accel),
        float(np.max(np.abs(accel))),
        float(np.max(np.abs(deflection))),
        float(np.max(np.abs(tyre_load))),
        float(np.max(np.abs(uf))),
        rms(uf),
        sampled,
        transmitted,
    )
    if dt is not None:
        from can_hil.sim.wk import iso2631

        d.update(iso2631(accel, dt))
    return d


def summary_values(
    rms_accel: float,
    peak_accel: float,
    max_defl: float,
    max_tyre_load: float,
    max_force: float,
    rms_force: float,
    sampled: int,
    transmitted: int,
) -> dict[str, float | int | bool | None]:
    """summary() from the run's statistics (m/s^2, m, 1, N), as the batched simulator keeps them.

    a_w (`aw_rms_mps2`) and the ISO 2631-1 6.3 keys are added by the caller: summary()
    for a single run, the batched simulator from its Wk filter carried across chunks."""
    return {
        "rms_accel_mps2": float(rms_accel),
        "peak_accel_mps2": float(peak_accel),
        "sampled": int(sampled),
        "transmitted": int(transmitted),
        "transmission_rate": transmission_rate(transmitted, sampled),
        "max_suspension_deflection_m": float(max_defl),
        "deflection_within_zmax": bool(max_defl < ZMAX),
        "max_normalized_tyre_load": float(max_tyre_load),
        "max_actuator_force_n": float(max_force),
        "rms_actuator_force_n": float(rms_force),
    }


def accel_psd(accel: np.ndarray, dt: float, nperseg: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD of the acceleration: (f in Hz, PSD in (m/s^2)^2/Hz)."""
    from scipy.signal import welch  # here, not at import: a sweep's workers never need it

    return welch(accel, fs=1.0 / dt, nperseg=min(nperseg, accel.size))


def run_summary(sc: Scenario, name: str, res: SimResult) -> dict[str, Any]:
    """The JSON object of one run: metrics plus everything needed to reproduce it."""
    d: dict[str, Any] = {"controller": name}
    d.update(
        summary(
            res.accel,
            res.deflection,
            res.tyre_load,
            res.uf,
            res.sampled,
            res.transmitted,
            dt=float(res.t[1] - res.t[0]) if res.t.size > 1 else None,
        )
    )
    d.update(sc.provenance())
    return d
