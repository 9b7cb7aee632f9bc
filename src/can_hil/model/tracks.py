"""The road under each of the four wheels: left/right tracks and the wheelbase delay.

The left track is the scenario's road exactly (the quarter car's road).  The
right track is the same road (`tracks = "both"`), flat (`"left"`: an obstacle
under the left wheels only, which rolls the body), or, for an ISO 8608 road, a
second random profile with a prescribed coherence to the left one.  The rear
wheels see their track wheelbase / V later: zr_rear(t) = zr(t - L / V), and
every road is flat (0) for t < 0.

Left/right coherence of an ISO 8608 road (`tracks = "both"`): each spatial
frequency n_i of the left sum of cosines (model/road.py: amplitude a_i, phase
phi_i) gets, on the right,

    a_i [ gamma(n_i) cos(2 pi n_i x + phi_i) + sqrt(1 - gamma(n_i)^2) cos(2 pi n_i x + psi_i) ]

with psi_i independent phases (seeded, SeedSequence([seed, 8608, 1])).  Both
tracks have the ISO 8608 PSD, and their coherence (magnitude) is gamma(n).  We
use the exponential model gamma(n) = exp(-kappa n B) (B = track width, m;
kappa dimensionless; the form of the isotropic-surface approximations in the
ride literature, e.g. D. Cebon, Handbook of Vehicle-Road Interaction, 1999,
ch. 3): long waves are common to both tracks, short ones independent.  The
default kappa = 4.6 gives gamma = 0.5 at n = 0.1 cycle/m on a 1.5 m track; it
is our choice, not fitted to a measured road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from can_hil.errors import InputError
from can_hil.model.road import ISO8608Road, Road, kmh

TRACKS = ("both", "left")
CHUNK = 2048  # times per block of the ISO sums (memory ~ CHUNK x n_waves)


@dataclass(frozen=True)
class Tracks:
    """Road height and rate under the four wheels FL, FR, RL, RR."""

    road: Road
    tracks: str = "both"
    wheelbase: float = 3.1  # m
    track_width: float = 1.5  # m, for the coherence model
    kappa: float = 4.6  # coherence decay, dimensionless
    identical: bool = False  # the same road under all four wheels at once (tests)

    def __post_init__(self) -> None:
        if self.tracks not in TRACKS:
            raise InputError(f"vehicle tracks must be one of {TRACKS}, got {self.tracks!r}")
        ok = isinstance(self.kappa, int | float) and math.isfinite(self.kappa)
        if not (ok and self.kappa >= 0):
            raise InputError(f"vehicle coherence_kappa must be a number >= 0, got {self.kappa!r}")

    def delay_s(self) -> float:
        """Time (s) between the front and the rear wheel crossing the same point."""
        return 0.0 if self.identical else self.wheelbase / kmh(self.road.speed_kmh)

    def left_right(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(zr_left, w_left, zr_right, w_right) at times t (s), same shape as t."""
        t = np.asarray(t, dtype=float)
        r = self.road
        if isinstance(r, ISO8608Road) and self.tracks == "both" and not self.identical:
            return self._iso_both(t)
        zl, wl = np.asarray(r.zr(t), dtype=float), np.asarray(r.w(t), dtype=float)
        if self.tracks == "left" and not self.identical:
            return zl, wl, np.zeros_like(zl), np.zeros_like(wl)
        return zl, wl, zl, wl

    def _iso_both(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Both tracks of an ISO 8608 road; the left one is the road's own zr(t), w(t)."""
        r = self.road
        assert isinstance(r, ISO8608Road)
        n, amp, phi = r._waves()
        gam = np.exp(-self.kappa * n * self.track_width)
        rng = np.random.default_rng(np.random.SeedSequence([r.seed, 8608, 1]))
        psi = rng.uniform(0, 2 * math.pi, n.size)
        v = kmh(r.speed_kmh)
        flat = t.ravel()
        out = np.zeros((4, flat.size))
        om = 2 * math.pi * n
        a1, a2 = amp * gam, amp * np.sqrt(1.0 - gam**2)
        step = np.diff(flat)
        uniform = flat.size > 1 and np.allclose(step, step[0], rtol=0, atol=1e-9 * abs(step[0]))
        if uniform:  # a uniform grid: one table of phase steps, one exact phasor per chunk
            mean_step = (flat[-1] - flat[0]) / (flat.size - 1)
            rot = np.exp(1j * np.outer(np.arange(CHUNK) * mean_step * v, om))
        for i in range(0, flat.size, CHUNK):
            tc = flat[i : i + CHUNK]
            if uniform:
                base = om * (tc[0] * v)
                p1 = rot[: tc.size] * np.exp(1j * (base + phi))
                p2 = rot[: tc.size] * np.exp(1j * (base + psi))
                c1, s1, c2, s2 = p1.real, p1.imag, p2.real, p2.imag
            else:
                arg = om * (tc[:, None] * v)
                c1, s1 = np.cos(arg + phi), np.sin(arg + phi)
                c2, s2 = np.cos(arg + psi), np.sin(arg + psi)
            zl = c1 @ amp
            dl = -(s1 @ (amp * om)) * v
            zr_ = c1 @ a1 + c2 @ a2
            dr = -(s1 @ (a1 * om) + s2 @ (a2 * om)) * v
            g, dg = _fade(tc * v, r.ramp_m)
            out[:, i : i + CHUNK] = [g * zl, g * dl + dg * v * zl, g * zr_, g * dr + dg * v * zr_]
        out[:, flat < 0] = 0.0
        zl_, wl_, zr_o, wr_o = (o.reshape(t.shape) for o in out)
        return zl_, wl_, zr_o, wr_o

    def wheels(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(zr, w) of shape t.shape + (4,) for FL, FR, RL, RR (m, m/s)."""
        t = np.asarray(t, dtype=float)
        lag = self.delay_s()
        m = _whole_steps(t, lag) if isinstance(self.road, ISO8608Road) else 0
        if m:  # the rear on the front's grid, m steps back: one ISO synthesis, not two
            step = (t[-1] - t[0]) / (t.size - 1)
            zl, wl, zr_, wr = self.left_right(t[0] + (np.arange(t.size + m) - m) * step)
            f, r = slice(m, None), slice(0, t.size)
            return (
                np.stack([zl[f], zr_[f], zl[r], zr_[r]], -1),
                np.stack([wl[f], wr[f], wl[r], wr[r]], -1),
            )
        zl, wl, zr_, wr = self.left_right(t)
        zl2, wl2, zr2, wr2 = self.left_right(t - lag) if lag else (zl, wl, zr_, wr)
        return np.stack([zl, zr_, zl2, zr2], -1), np.stack([wl, wr, wl2, wr2], -1)


def _whole_steps(t: np.ndarray, lag: float) -> int:
    """m > 0 when t is a uniform 1-D grid and lag (s) is m of its steps (to 1e-9 of a
    step), else 0.  The ISO road's sum of 400 cosines per track then needs evaluating
    only once, on the grid extended m steps back, for the front and the rear wheels
    (the same numbers to rounding: the rear's times t - lag are the grid's)."""
    if t.ndim != 1 or t.size < 2 or lag <= 0:
        return 0
    step = (t[-1] - t[0]) / (t.size - 1)
    if not step > 0 or not np.allclose(np.diff(t), step, rtol=0, atol=1e-9 * step):
        return 0
    m = round(lag / step)
    return m if m > 0 and abs(m * step - lag) <= 1e-9 * step else 0


def _fade(x: np.ndarray, ramp: float) -> tuple[np.ndarray, np.ndarray]:
    """The ISO road's smoothstep fade-in over `ramp` m (model/road.py) and its x-derivative."""
    if ramp <= 0:
        return (x >= 0).astype(float), np.zeros_like(x)
    s = np.clip(x / ramp, 0.0, 1.0)
    return s * s * (3 - 2 * s), np.where((x > 0) & (x < ramp), 6 * s * (1 - s) / ramp, 0.0)


def with_road(tr: Tracks, road: Road) -> Tracks:
    return replace(tr, road=road)
