"""The nodes' names and the controller's state labels, interface facts that the node classes and the ROS client
(which drives a running graph by these names) share."""

CONTROLLER_NODE = "altitude_controller"
SIMULATOR_NODE = "plant_simulator"
CONTROLLER_STATE_LABELS = (
    "z_hat_m",
    "v_hat_mps",
    "thrust_hat_n",
    "integrator_m_s",
    "thrust_cmd",
    "reference_m",
    "setpoint_m",
    "failsafe",
    "phase",  # 0 landed, 1 takeoff, 2 flight, 3 landing (flight.PHASES); the LTR estimator: 2 once initialised
)
