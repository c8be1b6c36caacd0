"""The closed-loop demo over ROS: the ROS client, scenarios, flight logs, figures."""

from altitude_lqg._compat import forward as _forward

__getattr__ = _forward(__name__)  # the names of the 0.1.0 module altitude_lqg.demo, deprecated
