"""Test-wide environment: DDS stays on loopback, in a ROS domain of this test run's own."""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# A domain per test run (0..101 are valid with Fast DDS's default ports); parallel runs differ.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("MPLBACKEND", "Agg")
# OpenBLAS threads on 4x4 matrices only contend for the 2 cores (a design search ran 14x slower).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import pytest


@pytest.fixture
def procs(tmp_path):
    """The node processes of one test (logs under tmp_path), stopped at its end."""
    from nodes_harness import log_dir

    from altitude_lqg.procs import ProcessSet, ros_env

    ps = ProcessSet(log_dir(tmp_path), env=ros_env())
    try:
        yield ps
    finally:
        ps.stop_all(grace_s=5.0)
