"""The host_timing hooks (test/host_timing.py): a marked test that fails while the host
steals the CPUs is reported skipped with the steal; unmarked, or on a quiet host, it fails."""

from __future__ import annotations

import pytest

pytest_plugins = ["pytester"]

pytestmark = pytest.mark.unit

INNER = """
import pytest
from rci_driver import scheduling
from host_timing import pytest_runtest_call, pytest_runtest_makereport  # noqa: F401

STEAL = {steal}
_t = [0.0]


def _steal():  # each test's call phase: STEAL s between its two reads
    _t[0] += STEAL
    return _t[0]


scheduling.host_steal_s = _steal
"""

TESTS = """
import pytest


@pytest.mark.host_timing
def test_marked():
    assert 1 == 2, "missed cycles"


def test_unmarked():
    assert 1 == 2


@pytest.mark.host_timing
def test_marked_passes():
    pass
"""


@pytest.mark.parametrize("steal, skipped", [(0.5, 1), (0.02, 0)])
def test_a_marked_failure_is_not_judged_only_while_the_host_steals(pytester, steal, skipped):
    pytester.makeconftest(INNER.format(steal=steal))
    pytester.makepyfile(test_inner=TESTS)
    result = pytester.runpytest_inprocess("-rs", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=2 - skipped, skipped=skipped)
    if skipped:
        result.stdout.fnmatch_lines(["*not judged: the host stole 0.50 s of CPU*missed cycles*"])
