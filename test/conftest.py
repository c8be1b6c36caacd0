"""Test-wide environment: DDS stays on loopback, in a ROS domain of this test run's own."""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# A domain per test run (0..101 are valid with Fast DDS's default ports); parallel runs differ.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
# pytest-xdist's workers (gw0, gw1, ...) run side by side: worker k in the run's domain + 1 + k (no worker: +0)
os.environ["ROS_DOMAIN_ID"] = str(
    (int(os.environ["ROS_DOMAIN_ID"]) + 1 + int(os.environ.get("PYTEST_XDIST_WORKER", "gw-1")[2:])) % 100
)
os.environ.setdefault("MPLBACKEND", "Agg")
# OpenBLAS threads on 4x4 matrices only contend for the 2 cores (a design search ran 14x slower).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import fcntl
import tempfile
from pathlib import Path

import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With pytest-xdist, each test holds a lock shared by the run's workers, a test marked ``realtime`` holds
    it alone (its figures depend on wall-clock timing: the other worker waits). Around setup, call and
    teardown, so a module's fixtures (a CI-sized report, a network namespace) are inside it too."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if not run:
        yield
        return
    alone = item.get_closest_marker("realtime") is not None
    base = Path(tempfile.gettempdir()) / f"altitude_lqg_tests_{run}"
    with open(f"{base}.gate", "a") as gate, open(f"{base}.lock", "a") as lock:
        # in turn at the gate: a realtime test waits there holding it, so the other worker cannot take the
        # shared lock again ahead of it (flock keeps no queue of waiters)
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            fcntl.flock(gate, fcntl.LOCK_UN)
        yield  # closing the file releases the lock


# The order the two workers take the files in (scripts/test.sh: --dist loadfile --no-loadscope-reorder), so
# that the wall time is not a long file started last: first the files with tests marked realtime (those tests
# first in their file: they run while the other worker waits, which must not be for a long shared test such
# as the CI-sized report's fixture), then the slowest files, slowest first (their tests' durations in the
# runs of 2026-12-22 on the 2 shared cores), then the rest in their collection order
REALTIME_FILES = ("test_two_hosts.py", "test_pipeline.py", "test_px4_bridge.py", "test_demo.py")
SLOW_FILES = (
    "test_report.py",  # the CI-sized report's fixture: 440 s
    "test_fused_estimator.py",  # 16-corner flights, one vehicle at a time in the node's estimator class
    "test_fused_faults.py",
    "test_reference_switch.py",  # its module fixture: 130 s
    "test_faults.py",  # 106 s
    "test_fused_nodes.py",  # 5 lockstep flights over ROS, 35-43 s each
    "test_nodes.py",
    "test_gust_over_ros.py",
    "test_design_cli.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(REALTIME_FILES + SLOW_FILES)}
    index = {id(item): i for i, item in enumerate(items)}

    def key(item):
        return rank.get(item.path.name, len(rank)), item.get_closest_marker("realtime") is None, index[id(item)]

    items.sort(key=key)


@pytest.fixture
def procs(tmp_path):
    """The node processes of one test (logs under tmp_path), stopped at its end."""
    from nodes_harness import log_dir

    from altitude_lqg.core.procs import ProcessSet, ros_env

    ps = ProcessSet(log_dir(tmp_path), env=ros_env())
    try:
        yield ps
    finally:
        ps.stop_all(grace_s=5.0)


@pytest.hookimpl(trylast=True)
def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """scripts/test.sh's whole time (set-up, smoke runs, suite), after the slowest tests and before the summary
    line, which stays the run's last line: the script exports its start (ALQ_TEST_T0, epoch seconds)."""
    t0 = os.environ.get("ALQ_TEST_T0")
    if not t0:
        return
    import time

    total = time.time() - float(t0)
    setup = os.environ.get("ALQ_TEST_SETUP_S")
    parts = f" (set-up, px4_msgs, ruff and smoke runs {setup} s, pytest {total - float(setup):.0f} s)" if setup else ""
    terminalreporter.write_sep("=", f"scripts/test.sh total {total:.0f} s = {total / 60:.1f} min{parts}")
