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
    with open(Path(tempfile.gettempdir()) / f"altitude_lqg_tests_{run}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        yield  # closing the file releases the lock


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
