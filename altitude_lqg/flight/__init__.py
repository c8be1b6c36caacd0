"""The flight controller of the default: phases, the reference trajectory, the control law around the fused filter."""

from altitude_lqg._compat import forward as _forward

__getattr__ = _forward(__name__)  # the names of the 0.1.0 module altitude_lqg.flight, deprecated
