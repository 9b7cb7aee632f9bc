"""docs/results.md and the README's results block are what the product computes now.

benchmarks/results.py regenerates every table (offline simulator and
design/ridelimit.py only: no SDP solve, no emulator run) and this test compares them
with the committed files: the text between the numbers must be equal, and every
number within one unit of its last printed digit or 0.1 % relative, whichever is
larger (`results.differences`), so last-bit BLAS differences between hosts pass and
a changed result fails.  After a deliberate change: `python benchmarks/results.py`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import results  # noqa: E402

pytestmark = pytest.mark.slow  # ~30 s CPU of simulator runs (longer on a loaded machine)


@pytest.fixture(scope="module")
def fresh() -> dict:
    return results.compute()


def test_results_page_is_regenerated(fresh: dict) -> None:
    committed = results.RESULTS.read_text()
    assert committed.startswith("# Results\n")
    bad = results.differences(committed, results.results_md(fresh))
    assert not bad, "docs/results.md is stale (python benchmarks/results.py):\n" + "\n".join(bad)


def test_readme_table_is_regenerated(fresh: dict) -> None:
    committed = results.readme_committed(results.README.read_text())
    bad = results.differences(committed, results.readme_block(fresh))
    assert not bad, "README results block is stale (python benchmarks/results.py):\n" + "\n".join(
        bad
    )


def test_comparison_catches_a_changed_figure() -> None:
    """The tolerance is one printed unit (or 0.1 %): within it passes, beyond it fails,
    and text is compared exactly."""
    d = results.differences
    assert d("| 1.2268 | 85 |", "| 1.2269 | 86 |") == []
    assert d("| 1.2268 | 85 |", "| 1.2280 | 85 |") == []  # 0.1 % relative
    assert d("| 1.2268 | 85 |", "| 1.2290 | 85 |") != []
    assert d("| 1.2268 | 85 |", "| 1.2268 | 87 |") != []
    assert d("RMS 2.4308 m/s^2", "RMS 2.4308 mm") != []
    assert d("-0.0 (+0.1)", "0.0 (0.1)") == []
    assert d("a\nb", "a") != []
