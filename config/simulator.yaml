# Defaults of the plant simulator node (`plant_simulator`); docs/nodes.md documents each.
# Use: --ros-args --params-file config/simulator.yaml (or the launch file).
# Generated from altitude_lqg/config/params.py: python -m altitude_lqg.config.params --write
/**:
  ros__parameters:
    lockstep: false  # publish /clock and advance one control period per thrust_cmd [read-only]
    control_rate_hz: 1000.0  # control period = 1/control_rate_hz [Hz] [read-only]
    physics_rate_hz: 1000.0  # plant integration rate, a multiple of control_rate_hz, >= 1000 [Hz] [read-only]
    duration_s: 0.0  # stop after this much simulated time; 0 = run until stopped [s]
    pause_at_s: 0.0  # lockstep: stop advancing when the simulated time reaches this (0 = never); set it later to resume, e.g. after sending a setpoint at an exact time [s]
    lockstep_resend_s: 1.0  # lockstep: re-send /clock if no command within this wall time [s]
    command_timeout_s: 0.5  # real time: no fresh thrust command for this long -> command_timeout_action [s]
    command_timeout_action: "zero"  # what the vehicle does when the commands stop: zero = motors off (an ESC's signal-loss cut-off), hold = keep the last command (zero, hold)
    plant_file: ""  # plant parameter file ('' = packaged config/plant.yaml) [read-only]
    plant_draw: "nominal"  # nominal plant or a seeded random draw inside the Table 1 box (nominal, random) [read-only]
    seed: 0  # seed of the plant draw, sensor noise and turbulence [read-only]
    m: 0.0  # explicit plant parameter m (0 = from plant_draw) [read-only]
    tau: 0.0  # explicit plant parameter tau (0 = from plant_draw) [read-only]
    zeta: 0.0  # explicit plant parameter zeta (0 = from plant_draw) [read-only]
    tmax: 0.0  # explicit plant parameter tmax (0 = from plant_draw) [read-only]
    initial_altitude_m: 0.0  # initial altitude; 0 = on the ground, > 0 = hovering there [m] [read-only]
    reference_pressure_pa: 101325.0  # static pressure at altitude 0 [Pa] [read-only]
    home_altitude_m: 350.0  # GPS altitude (above mean sea level) of altitude 0 [m] [read-only]
    home_latitude_deg: 47.0707  # GPS latitude reported [deg] [read-only]
    home_longitude_deg: 15.4395  # GPS longitude reported [deg] [read-only]
    ground_truth_rate_hz: 100.0  # ground_truth publication rate (0 = every control period) [Hz] [read-only]
    frame_prefix: ""  # prepended to every frame id the node publishes (several vehicles: 'uav1/') [read-only]
    frame_id: "odom"  # frame_id of ground_truth, slam/pose and px4/altitude [read-only]
    child_frame_id: "base_link"  # the vehicle's frame: child_frame_id of ground_truth (and of slam/pose as Odometry) [read-only]
    slam_msg_type: "pose"  # message type on slam_topic (odometry and pose_with_covariance carry the noise variance in pose covariance[14]) (pose, odometry, pose_with_covariance) [read-only]
    thrust_topic: "thrust_cmd"  # thrust command subscription (std_msgs/Float64) [read-only]
    thrust_setpoint_topic: "thrust_setpoint"  # stamped thrust command subscription (geometry_msgs/Vector3Stamped), preferred in real time [read-only]
    ground_truth_topic: "ground_truth"  # true state publication [read-only]
    pressure_topic: "sensors/pressure"  # barometer publication [read-only]
    gps_topic: "sensors/gps"  # GPS publication [read-only]
    gps_velocity_topic: "sensors/gps/velocity"  # GPS vertical velocity publication (TwistStamped, with each fix) [read-only]
    slam_topic: "slam/pose"  # SLAM pose publication [read-only]
    px4_topic: "px4/altitude"  # PX4-style altitude publication (PoseWithCovarianceStamped) [read-only]
    wind:
      steady_mps: 0.0  # steady vertical wind, positive up [m/s] [read-only]
      gust_start_s: [0.0]  # 1-cosine gust start times (empty list: [] is not typed in ROS, so gusts with amplitude 0 are none) [s] [read-only]
      gust_duration_s: [1.0]  # gust durations [s] [read-only]
      gust_amplitude_mps: [0.0]  # gust peak amplitudes [m/s] [read-only]
      turbulence_sigma_mps: 0.0  # Dryden turbulence std [m/s] [read-only]
      turbulence_length_m: 10.0  # Dryden scale length L [m] [read-only]
      airspeed_mps: 5.0  # speed carrying the turbulence past the vehicle [m/s] [read-only]
    pressure:
      frame_id: "baro"  # frame_id of the barometer's FluidPressure [read-only]
      enabled: true  # publish the pressure sensor
      rate_hz: 50.0  # pressure sample rate [Hz]
      noise_std_m: 0.05  # pressure white altitude noise std [m]
      latency_s: 0.0  # pressure delay of each sample [s]
      drift_std_m_per_sqrt_s: 0.002  # pressure random-walk bias [m/sqrt(s)]
      dropout_rate_hz: 0.0  # pressure dropouts per second [1/s]
      dropout_s: 0.0  # pressure dropout length [s]
      bias_m: 0.0  # fault injection: pressure altitude offset [m]
      frozen: false  # fault injection: pressure repeats its last value
    gps:
      frame_id: "gps"  # frame_id of the GPS fixes and their velocity [read-only]
      enabled: true  # publish the gps sensor
      rate_hz: 5.0  # gps sample rate [Hz]
      noise_std_m: 1.0  # gps white altitude noise std [m]
      latency_s: 0.1  # gps delay of each sample [s]
      velocity_noise_std_mps: 0.1  # GPS vertical velocity noise (published on gps_velocity_topic; 0 = none) [m/s]
      drift_std_m_per_sqrt_s: 0.0  # gps random-walk bias [m/sqrt(s)]
      dropout_rate_hz: 0.0  # gps dropouts per second [1/s]
      dropout_s: 0.0  # gps dropout length [s]
      bias_m: 0.0  # fault injection: gps altitude offset [m]
      frozen: false  # fault injection: gps repeats its last value
    slam:
      enabled: true  # publish the slam sensor
      rate_hz: 30.0  # slam sample rate [Hz]
      noise_std_m: 0.01  # slam white altitude noise std [m]
      latency_s: 0.03  # slam delay of each sample [s]
      drift_std_m_per_sqrt_s: 0.0  # slam random-walk bias [m/sqrt(s)]
      dropout_rate_hz: 0.02  # slam dropouts per second [1/s]
      dropout_s: 0.5  # slam dropout length [s]
      bias_m: 0.0  # fault injection: slam altitude offset [m]
      frozen: false  # fault injection: slam repeats its last value
    px4:
      enabled: false  # publish the px4 sensor
      rate_hz: 50.0  # px4 sample rate [Hz]
      noise_std_m: 0.01  # px4 white altitude noise std [m]
      latency_s: 0.0  # px4 delay of each sample [s]
      drift_std_m_per_sqrt_s: 0.0  # px4 random-walk bias [m/sqrt(s)]
      dropout_rate_hz: 0.0  # px4 dropouts per second [1/s]
      dropout_s: 0.0  # px4 dropout length [s]
      bias_m: 0.0  # fault injection: px4 altitude offset [m]
      frozen: false  # fault injection: px4 repeats its last value
