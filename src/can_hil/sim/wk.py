"""ISO 2631-1:1997 Wk frequency weighting (vertical whole-body vibration, seated).

Used for the Wk-weighted r.m.s. a_w of every run (`sim/metrics.py`) and as the
comfort weight of the comfort design (`design/synthesis/comfort.py`).

Wk(s) = Hh(s) Hl(s) Ht(s) Hs(s)  (ISO 2631-1 Annex A, Table A.2; same definition in
ISO 8041), with w_i = 2 pi f_i:

  band-limiting high-pass  Hh = s^2 / (s^2 + w1 s/Q1 + w1^2)        f1 = 0.4 Hz,  Q1 = 1/sqrt(2)
  band-limiting low-pass   Hl = w2^2 / (s^2 + w2 s/Q2 + w2^2)       f2 = 100 Hz,  Q2 = 1/sqrt(2)
  a-v transition           Ht = (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2)
                                                                     f3 = f4 = 12.5 Hz, Q4 = 0.63
  upward step              Hs = (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2) * (w5/w6)^2
                                                                     f5 = 2.37 Hz, Q5 = 0.91,
                                                                     f6 = 3.35 Hz, Q6 = 0.91
(The (w5/w6)^2 factor, i.e. Hs written with monic quadratics as
(s^2 + w5 s/Q5 + w5^2)/(s^2 + w6 s/Q6 + w6^2), is what makes |Wk(1 Hz)| = 0.482 as in
Table 3 of ISO 2631-1; checked in tests/test_wk.py against the tabulated nominal values.)

Units: input acceleration m/s^2, output frequency-weighted acceleration m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

F1, Q1 = 0.4, 1 / math.sqrt(2)
F2, Q2 = 100.0, 1 / math.sqrt(2)
F3, F4, Q4 = 12.5, 12.5, 0.63
F5, Q5, F6, Q6 = 2.37, 0.91, 3.35, 0.91


def wk_tf(band_limited: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Analog Wk as (num, den) polynomials in s (rad/s).  band_limited=False drops Hh, Hl."""
    w1, w2, w3, w4, w5, w6 = (2 * math.pi * f for f in (F1, F2, F3, F4, F5, F6))
    num = np.polymul([1 / w3, 1.0], [1.0, w5 / Q5, w5**2])
    den = np.polymul([1 / w4**2, 1 / (Q4 * w4), 1.0], [1.0, w6 / Q6, w6**2])
    if band_limited:
        num = np.polymul(num, [w2**2, 0.0, 0.0])
        den = np.polymul(den, np.polymul([1.0, w1 / Q1, w1**2], [1.0, w2 / Q2, w2**2]))
    return num, den


def wk_sections(band_limited: bool = True) -> list[tuple[list[float], list[float]]]:
    """Analog Wk as its factors Ht, Hs (and Hh, Hl): (num, den) in s, each of degree <= 2."""
    w1, w2, w3, w4, w5, w6 = (2 * math.pi * f for f in (F1, F2, F3, F4, F5, F6))
    out = [
        ([1 / w3, 1.0], [1 / w4**2, 1 / (Q4 * w4), 1.0]),
        ([1.0, w5 / Q5, w5**2], [1.0, w6 / Q6, w6**2]),
    ]
    if band_limited:
        out += [([1.0, 0.0, 0.0], [1.0, w1 / Q1, w1**2]), ([w2**2], [1.0, w2 / Q2, w2**2])]
    return out


def wk_zpk(band_limited: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Analog Wk as zeros, poles (rad/s) and gain."""
    from scipy import signal  # here, not at import: a sweep's workers never need it

    z, p, k = signal.tf2zpk(*wk_tf(band_limited))
    return z, p, float(k)


def wk_ss(band_limited: bool = True) -> tuple[np.ndarray, ...]:
    """Analog Wk state space (A, B, C, D), balanced-ish for numerics."""
    from scipy import signal

    z, p, k = wk_zpk(band_limited)
    A, B, C, D = signal.zpk2ss(z, p, k)
    return A, B, C, D


def wk_mag(f: np.ndarray | float, band_limited: bool = True) -> np.ndarray:
    """|Wk(j 2 pi f)|, f in Hz."""
    num, den = wk_tf(band_limited)
    s = 2j * math.pi * np.asarray(f, dtype=float)
    return np.abs(np.polyval(num, s) / np.polyval(den, s))


def _bilinear(c: list[float], K: float) -> np.ndarray:
    """c2 s^2 + c1 s + c0 (highest power first, degree <= 2) at s = K (z - 1) / (z + 1),
    times (z + 1)^2 / z^2: the coefficients of z^0, z^-1, z^-2."""
    c2, c1, c0 = np.pad(np.asarray(c, dtype=float), (3 - len(c), 0))
    return np.array([c2 * K * K + c1 * K + c0, 2.0 * (c0 - c2 * K * K), c2 * K * K - c1 * K + c0])


def wk_discrete(dt: float, band_limited: bool = True) -> np.ndarray:
    """Discrete Wk for signals sampled at dt (s): the bilinear transform
    s = (2 / dt) (z - 1) / (z + 1) of each factor of wk_sections (the transform of a
    product is the product of the transforms), as second-order sections (sos, the
    layout of scipy.signal.sosfilt: b0 b1 b2 1 a1 a2).  At dt = 1 ms the magnitude
    error is < 0.05 dB up to 31.5 Hz (tests/test_wk.py)."""
    K = 2.0 / dt
    rows = []
    for num, den in wk_sections(band_limited):
        b, a = _bilinear(num, K), _bilinear(den, K)
        rows.append(np.concatenate([b / a[0], a / a[0]]))
    return np.array(rows)


def aw_filter(acc: np.ndarray, dt: float, band_limited: bool = True) -> np.ndarray:
    """Wk-weighted acceleration time history (m/s^2), causal filter from rest."""
    from scipy import signal

    return signal.sosfilt(wk_discrete(dt, band_limited), np.asarray(acc, dtype=float))


def aw_rms(acc: np.ndarray, dt: float, band_limited: bool = True) -> float:
    """ISO 2631-1 frequency-weighted r.m.s. acceleration a_w (m/s^2) over the whole record."""
    a = aw_filter(acc, dt, band_limited)
    return float(np.sqrt(np.mean(a * a)))


#: ISO 2631-1 6.3.2: the integration time of the running r.m.s. behind MTVV (s)
MTVV_TAU_S = 1.0
#: ISO 2631-1 6.3.3: above these ratios the basic method (a_w) underestimates the
#: effect of shocks and MTVV or VDV is to be reported beside it
MTVV_RATIO_LIMIT = 1.5
VDV_RATIO_LIMIT = 1.75
CREST_FACTOR_LIMIT = 9.0


def running_rms(aw: np.ndarray, dt: float, tau: float = MTVV_TAU_S) -> np.ndarray:
    """ISO 2631-1 eq. 6.2: the running r.m.s. of the weighted acceleration aw (m/s^2),
    a_w(t0) = [1/tau integral_{t0 - tau}^{t0} a_w(t)^2 dt]^(1/2), integration time tau (s),
    one value per sample (m/s^2).  Before the record the signal is taken as zero (the
    filter is at rest there), so the first tau seconds average over part of a window."""
    a2 = np.square(np.asarray(aw, dtype=float))
    w = max(1, round(tau / dt))
    cs = np.cumsum(a2)
    win = cs.copy()
    win[w:] -= cs[:-w]
    return np.sqrt(np.maximum(win, 0.0) * dt / tau)


def mtvv(aw: np.ndarray, dt: float, tau: float = MTVV_TAU_S) -> float:
    """ISO 2631-1 eq. 6.4: maximum transient vibration value, the largest running r.m.s.
    (eq. 6.2, tau = 1 s) over the record (m/s^2); aw the weighted acceleration (m/s^2)."""
    return float(np.max(running_rms(aw, dt, tau))) if np.size(aw) else 0.0


def vdv(aw: np.ndarray, dt: float) -> float:
    """ISO 2631-1 eq. 6.5: fourth-power vibration dose value
    (integral a_w(t)^4 dt)^(1/4) over the record (m/s^1.75); aw in m/s^2, dt in s."""
    a2 = np.square(np.asarray(aw, dtype=float))
    return float((np.sum(a2 * a2) * dt) ** 0.25)


def iso2631_values(
    aw_rms_mps2: float, aw_peak_mps2: float, mtvv_mps2: float, vdv_mps175: float, T_s: float
) -> dict[str, float | None]:
    """The keys of the additional methods of ISO 2631-1 6.3 from the record's a_w (m/s^2),
    peak |a_w| (m/s^2), MTVV (m/s^2), VDV (m/s^1.75) and duration T (s):

      crest_factor   peak |a_w| / a_w (6.2.1; above 9 the basic method may not suffice)
      mtvv_mps2      MTVV, tau = 1 s (6.3.2)
      vdv_mps175     VDV (6.3.3)
      mtvv_aw_ratio  MTVV / a_w (6.3.3: additional method important above 1.5)
      vdv_aw_ratio   VDV / (a_w T^(1/4)) (6.3.3: above 1.75)

    The ratios are None when a_w is 0 (no vibration)."""
    ok = aw_rms_mps2 > 0.0
    return {
        "crest_factor": float(aw_peak_mps2 / aw_rms_mps2) if ok else None,
        "mtvv_mps2": float(mtvv_mps2),
        "vdv_mps175": float(vdv_mps175),
        "mtvv_aw_ratio": float(mtvv_mps2 / aw_rms_mps2) if ok else None,
        "vdv_aw_ratio": float(vdv_mps175 / (aw_rms_mps2 * T_s**0.25)) if ok else None,
    }


def iso2631(acc: np.ndarray, dt: float) -> dict[str, float | None]:
    """ISO 2631-1 of an unweighted acceleration record acc (m/s^2, step dt s): a_w
    (`aw_rms_mps2`) and the additional methods of 6.3 (iso2631_values), all from one
    causal Wk filter from rest (aw_filter)."""
    a = aw_filter(acc, dt)
    r = float(np.sqrt(np.mean(a * a))) if a.size else 0.0
    pk = float(np.max(np.abs(a))) if a.size else 0.0
    return {"aw_rms_mps2": r} | iso2631_values(r, pk, mtvv(a, dt), vdv(a, dt), a.size * dt)


def format_iso2631(d: dict) -> str:
    """One line: crest factor, MTVV, VDV and the ratios against the ISO 2631-1 limits."""
    if d.get("crest_factor") is None:
        return f"no vibration (a_w = 0); MTVV {d['mtvv_mps2']:.4f} m/s^2"

    def cmp(v: float, lim: float) -> str:
        return f"{v:.2f} {'>' if v > lim else '<='} {lim:g}"

    return (
        f"crest factor {cmp(d['crest_factor'], CREST_FACTOR_LIMIT)}, "
        f"MTVV {d['mtvv_mps2']:.4f} m/s^2 (MTVV/a_w {cmp(d['mtvv_aw_ratio'], MTVV_RATIO_LIMIT)}), "
        f"VDV {d['vdv_mps175']:.4f} m/s^1.75 "
        f"(VDV/(a_w T^1/4) {cmp(d['vdv_aw_ratio'], VDV_RATIO_LIMIT)})"
    )
