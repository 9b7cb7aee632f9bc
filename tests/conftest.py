"""Which tests run alone: the real-time ones.

`make test` runs the suite in two passes: ``-m "not serial"`` on two pytest-xdist
workers (CPU-bound, deterministic tests; ``--dist loadfile``, so that a module's
fixtures, designs and certificates among them, are computed once), then ``-m serial``
in one process.  A test
is ``serial`` when it runs ECU processes against the wall clock (marker ``netns``: the
emulator on a udp_multicast bus), is in a module of :data:`REALTIME_MODULES` (timed
stalls of real processes) or is one of :data:`REALTIME_TESTS` (a race against a
running process), where a second worker would steal the CPU that the deadlines assume.
"""

from __future__ import annotations

import pytest

#: Modules whose tests measure real time without the netns marker.
REALTIME_MODULES = {"test_stallmon.py"}
#: Single tests that race a real process: a real SIGINT must reach `can-hil sweep` while
#: it runs (on two busy workers the 15 s campaign once finished before the poll saw a part).
REALTIME_TESTS = {"test_sweep.py::test_ctrl_c_keeps_finished_batches_then_resume"}


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "serial: real-time test, run outside the xdist workers (tests/conftest.py)"
    )


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        test = f"{item.path.name}::{item.name}"
        if (
            item.get_closest_marker("netns")
            or item.path.name in REALTIME_MODULES
            or test in REALTIME_TESTS
        ):
            item.add_marker(pytest.mark.serial)
