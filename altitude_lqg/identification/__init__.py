"""Plant identification from rosbag2 recordings."""

from altitude_lqg._compat import forward as _forward

__getattr__ = _forward(__name__)  # the names of the 0.1.0 module altitude_lqg.identification, deprecated
