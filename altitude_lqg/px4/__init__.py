"""PX4: the offboard bridge's core, its link and clock, lockstep, ULog and bag identification."""

from altitude_lqg._compat import forward as _forward

__getattr__ = _forward(__name__)  # the names of the 0.1.0 module altitude_lqg.px4, deprecated
