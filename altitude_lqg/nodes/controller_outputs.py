"""The controller node's outputs besides the command: the estimate (``altitude_estimate``, with the estimator's
variances), ``controller_state`` and /diagnostics (the estimator's values, the node's timing and clock
counters, a level and message from the estimator's state)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry

from altitude_lqg.nodes.common import diagonal_covariance, s_to_stamp

if TYPE_CHECKING:
    from altitude_lqg.nodes.controller_ros import AltitudeControllerNode


class EstimateOutputs:
    """The estimate and diagnostics publishing of an :class:`~altitude_lqg.nodes.controller_ros.AltitudeControllerNode`
    (its publishers), through the estimator interface only."""

    def __init__(self, node: AltitudeControllerNode) -> None:
        self.node = node

    def publish_estimate(self, now: float) -> None:
        node = self.node
        e = node.estimator
        assert e is not None
        z, v, thrust_n, x_i = e.state()
        m = Odometry()
        s_to_stamp(now, m.header.stamp)
        m.header.frame_id = node.frame_id
        m.child_frame_id = node.child_frame_id
        m.pose.pose.position.z = z
        m.pose.pose.orientation.w = 1.0
        m.twist.twist.linear.z = v
        # the estimator's own variances of z and z' (index 14: z, linear z); the entries it does not estimate,
        # and an estimate it cannot vouch for (LTR before its first sample or without a source: inf), get
        # UNKNOWN_VARIANCE
        var_z, var_v = e.estimate_variances()
        m.pose.covariance = diagonal_covariance(var_z)
        m.twist.covariance = diagonal_covariance(var_v)
        node.estimate_pub.publish(m)
        node._state_msg.data = [
            z,
            v,
            thrust_n,
            x_i,
            float(e.u),
            float(e.info.r_m),
            float(e.setpoint_m),
            1.0 if e.info.failsafe else 0.0,
            float(e.phase_index),
        ]
        node.state_pub.publish(node._state_msg)

    def diagnostics_values(self, now: float) -> dict[str, str]:
        node = self.node
        assert node.estimator is not None
        st = node.estimator.diagnostics(now)
        out = {k: (f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in st.items()}
        out.update(node.timing.values(time.monotonic()))
        out["clock.repeats"] = str(node.clock_repeats)
        out["clock.backwards"] = str(node.clock_backwards)
        out["px4_state.rejected"] = str(node.px4_state_rejected)
        return out

    def publish_diagnostics(self, now: float) -> None:
        node = self.node
        e = node.estimator
        assert e is not None
        values = self.diagnostics_values(now)
        if e.info.failsafe:
            level = DiagnosticStatus.ERROR
            msg = (
                "waiting for the first altitude measurement"
                if e.failsafe_entries == 0
                else "failsafe descent: no altitude source"
            )
        elif e.active != e.requested:
            level = DiagnosticStatus.WARN
            msg = f"fallback: {e.active} active, {e.requested} unavailable"
        else:
            level = DiagnosticStatus.OK
            msg = f"{e.active} active"
        status = DiagnosticStatus(
            level=level,
            name=f"{node.get_fully_qualified_name()}: altitude estimator",
            message=msg,
            hardware_id="altitude_lqg",
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
        arr = DiagnosticArray(status=[status])
        s_to_stamp(now, arr.header.stamp)
        node.diag_pub.publish(arr)
