"""Test-wide environment: DDS stays on loopback, in a ROS domain of this test run's own."""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# A domain per test run (0..101 are valid with Fast DDS's default ports); parallel runs differ.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("MPLBACKEND", "Agg")
# OpenBLAS threads on 4x4 matrices only contend for the 2 cores (a design search ran 14x slower).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
