"""Simulation and test support that is not part of the flown product: sensor fault schedules
(:mod:`~altitude_lqg.testing.faults`) and synthetic flight bags (:mod:`~altitude_lqg.testing.synthetic_bags`),
used by the tests, the benchmarks and the identification benchmark."""
