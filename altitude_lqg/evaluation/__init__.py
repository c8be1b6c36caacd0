"""The paper's analysis and more: Monte Carlo, gusts, turbulence, the PX4-style baseline, the design search, figures."""

from altitude_lqg._compat import forward as _forward

__getattr__ = _forward(__name__)  # the names of the 0.1.0 module altitude_lqg.evaluation, deprecated
