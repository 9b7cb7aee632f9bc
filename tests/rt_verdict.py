"""What a real-time emulator test may conclude from a run: only what its own verdict allows.

`can-hil run` judges its timing (emulator/verdict.py).  A run that kept real time
must match the offline simulator; one that did not says so (exit status 3, the
ride numbers set aside under `ride_not_valid`) and its ride numbers are no
evidence either way: the test reports it as an expected failure, with the
verdict's reasons, instead of passing or failing on a number the run disowned.
"""

from __future__ import annotations

from typing import Any

import pytest

from can_hil.emulator import verdict


def check_exit(returncode: int, summary: dict[str, Any]) -> None:
    """Exit status 0 for a run that kept real time, 3 for one that did not; the summary's
    ride numbers set aside exactly when not."""
    v = summary["realtime"]
    assert v["verdict"] in (verdict.KEPT, verdict.NOT_KEPT, verdict.VIRTUAL), v
    assert returncode == (0 if v["kept"] else verdict.EXIT_NOT_REAL_TIME), (returncode, v)
    assert (verdict.RIDE_NOT_VALID in summary) == (not v["kept"]), list(summary)
    assert bool(v["reasons"]) == (not v["kept"]), v


def require_real_time(summary: dict[str, Any]) -> None:
    """xfail, with the run's own reasons, when the run did not keep real time."""
    v = summary["realtime"]
    if not v["kept"]:
        assert "rms_vs_offline_percent" not in summary
        pytest.xfail(f"{verdict.NOT_KEPT}: " + "; ".join(v["reasons"]))


def ride_numbers(summary: dict[str, Any], returncode: int) -> dict[str, Any]:
    """The summary, for a test about to compare its ride numbers with offline (its exit
    status checked against its verdict); xfails (with the run's own reasons) when the
    run did not keep real time."""
    check_exit(returncode, summary)
    require_real_time(summary)
    return summary
