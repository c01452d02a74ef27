"""Hooks (imported by conftest.py) for tests marked `host_timing`: real-time processes
answering within ms, whose outcome (success rates, no reflex while the host stalls a client)
depends on the host running them in time."""

from __future__ import annotations

import pytest

from rci_driver import scheduling

HOST_STEAL_LIMIT_S = 0.1  # s of host steal during one test (both vCPUs), see below


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    before = scheduling.host_steal_s()
    yield
    item.host_steal_s = scheduling.host_steal_s() - before


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A `host_timing` test that fails while the hypervisor took the CPUs from this VM for
    HOST_STEAL_LIMIT_S or more (/proc/stat steal: a quiet host here steals under 0.01 s a
    minute; the CI runs that failed these tests stole 50-66 s in 11 min) is reported skipped,
    with the steal and the failure: its timing was the host's, not the code's, and it was not
    judged. Any other failure, and any failure of it on a quiet host, fails."""
    outcome = yield
    report = outcome.get_result()
    stolen = getattr(item, "host_steal_s", 0.0)
    if (report.when == "call" and report.failed and stolen >= HOST_STEAL_LIMIT_S
            and item.get_closest_marker("host_timing") is not None):
        what = call.excinfo.typename if call.excinfo else ""
        line = str(call.excinfo.value).splitlines()[0][:300] if call.excinfo else ""
        report.outcome = "skipped"
        report.longrepr = (str(item.path), item.location[1] or 0,
                           f"not judged: the host stole {stolen:.2f} s of CPU during this test "
                           f"(limit {HOST_STEAL_LIMIT_S} s); it failed with {what}: {line}")
