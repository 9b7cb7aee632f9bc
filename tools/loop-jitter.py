#!/usr/bin/env python3
"""Measure how late a periodic Python loop wakes up (not a test).

    tools/loop-jitter.py [--period-ms 1] [--seconds 5]
    tools/vcan-guest -- python3 tools/loop-jitter.py --period-ms 1

Absolute-deadline loop with time.sleep; prints the wake-up lateness
(median, p90, p99, max) and how many periods were overrun by a whole period.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time


def measure(period_s: float, seconds: float) -> list[float]:
    n = max(1, int(seconds / period_s))
    late = []
    t_next = time.perf_counter() + period_s
    for _ in range(n):
        delay = t_next - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        now = time.perf_counter()
        late.append(now - t_next)
        t_next += period_s
        if now > t_next:  # overran: skip the missed deadlines, count them
            t_next += period_s * int((now - t_next) / period_s + 1)
    return late


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    period = a.period_ms / 1000.0
    late = sorted(measure(period, a.seconds))
    q = statistics.quantiles(late, n=100)
    missed = sum(1 for x in late if x >= period)
    ms = 1000.0
    print(
        f"{os.uname().release}: period {a.period_ms:g} ms, {len(late)} wake-ups: lateness "
        f"median {statistics.median(late) * ms:.3f} ms, p90 {q[89] * ms:.3f} ms, "
        f"p99 {q[98] * ms:.3f} ms, max {late[-1] * ms:.3f} ms; "
        f"late by >= 1 period: {missed}"
    )


if __name__ == "__main__":
    main()
