"""Bounded, seeded, in-order network delay (section 2.4).

Each released packet gets a requested delay tau in [tau_m, tau_M]; its
arrival is max(send + tau, previous arrival), so packets never overtake
each other and the actual delay stays inside the bounds (the previous
packet arrived by prev_send + tau_M < send + tau_M).
"""

from __future__ import annotations

import math

import numpy as np

from can_hil.control.controller import check_network
from can_hil.errors import InputError

DISTRIBUTIONS = ("uniform", "min", "max")


def draw_delays(
    rng: np.random.Generator, distribution: str, tau_m: float, tau_M: float, size: int | None = None
) -> float | np.ndarray:
    """Requested delays (s): one (size None) or `size` in a row from the same stream.

    rng.uniform(a, b, size=n) yields the same numbers as n calls of
    rng.uniform(a, b), so a batched run that draws its packets' delays at once
    sees the delays a BoundedDelay draws one packet at a time."""
    if distribution == "min":
        return tau_m if size is None else np.full(size, tau_m)
    if distribution == "max":
        return tau_M if size is None else np.full(size, tau_M)
    if size is None:
        return float(rng.uniform(tau_m, tau_M))
    return rng.uniform(tau_m, tau_M, size=size)


def grid_bounds(tau_m: float, tau_M: float, dt: float) -> tuple[int, int]:
    """(lo, hi): the grid points (steps of dt s) inside [tau_m, tau_M]."""
    lo, hi = math.ceil(tau_m / dt - 1e-9), math.floor(tau_M / dt + 1e-9)
    if hi < lo:
        raise InputError(f"step {dt} s too coarse for delay bounds [{tau_m}, {tau_M}] s")
    return lo, hi


def arrival_steps(send_step, tau, dt: float, lo, hi, last_arrival):
    """In-order arrival step(s): max(send + clip(round(tau / dt), lo, hi), last_arrival).

    Scalars (BoundedDelay) or arrays over a batch of loops (the batched
    simulator); round half to even in both."""
    n = np.minimum(np.maximum(np.rint(np.divide(tau, dt)), lo), hi)
    return np.maximum(send_step + n, last_arrival)


class BoundedDelay:
    def __init__(
        self, tau_m: float, tau_M: float, seed: int = 0, distribution: str = "uniform"
    ) -> None:
        check_network(1.0, tau_m, tau_M)
        if distribution not in DISTRIBUTIONS:
            raise InputError(f"delay distribution must be one of {DISTRIBUTIONS}")
        self.tau_m, self.tau_M = float(tau_m), float(tau_M)
        self.distribution = distribution
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.last_arrival = -math.inf

    def draw(self) -> float:
        """Requested delay (s)."""
        return float(draw_delays(self.rng, self.distribution, self.tau_m, self.tau_M))

    def schedule(self, send_time: float) -> tuple[float, float]:
        """(arrival time s, requested delay s) for a packet sent at send_time (s)."""
        tau = self.draw()
        arrival = max(send_time + tau, self.last_arrival)
        self.last_arrival = arrival
        return arrival, tau

    def schedule_steps(self, send_step: int, dt: float) -> tuple[int, float]:
        """Same on a fixed-step grid: (arrival step, requested delay s).

        The delay is rounded to the grid and kept within the bounds' grid
        points, so a fixed-step receiver sees a delay inside [tau_m, tau_M].
        """
        tau = self.draw()
        lo, hi = grid_bounds(self.tau_m, self.tau_M, dt)
        arrival = int(arrival_steps(send_step, tau, dt, lo, hi, self.last_arrival))
        self.last_arrival = arrival
        return arrival, tau


class ReplayDelay(BoundedDelay):
    """The arrivals a run actually had, replayed: send step -> arrival step.

    For re-simulating an emulated run offline with the delays its actuator
    saw (the emulator's own randomness and timing taken out, so what is left
    of a difference is the emulator's).  A packet the recorded run never
    applied (its trigger decided otherwise, or the sample was lost) gets a
    seeded draw, as BoundedDelay would, and is counted in `unmatched`; with
    lost="drop" it never arrives instead (arrival step -1: the step-by-step
    simulation drops it), as it never reached the recorded run's controller.
    """

    def __init__(
        self,
        arrivals: dict[int, int],
        tau_m: float,
        tau_M: float,
        seed: int = 0,
        distribution: str = "uniform",
        lost: str = "draw",
    ) -> None:
        super().__init__(tau_m, tau_M, seed=seed, distribution=distribution)
        self.arrivals = dict(arrivals)
        self.lost = lost
        self.matched = 0
        self.unmatched = 0

    def schedule_steps(self, send_step: int, dt: float) -> tuple[int, float]:
        a = self.arrivals.get(int(send_step))
        if a is None:
            self.unmatched += 1
            if self.lost == "drop":
                return -1, float("nan")
            return super().schedule_steps(send_step, dt)
        self.matched += 1
        arrival = max(int(a), int(send_step) + 1, self.last_arrival)
        self.last_arrival = arrival
        return int(arrival), (arrival - send_step) * dt
