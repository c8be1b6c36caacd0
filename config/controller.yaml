# Defaults of the altitude controller node (`controller`, node altitude_controller); docs/nodes.md
# documents each. Use: --ros-args --params-file config/controller.yaml (or the launch file).
# Generated from altitude_lqg/config/params.py: python -m altitude_lqg.config.params --write
/**:
  ros__parameters:
    gains_file: ""  # gains file written by `design` ('' = design at start-up) [read-only]
    plant_file: ""  # plant file for the start-up design ('' = packaged) [read-only]
    rate_hz: 1000.0  # control rate [Hz] [read-only]
    lockstep: false  # tick once per /clock message (simulator lockstep) [read-only]
    sensor_source: "pressure"  # altitude source (pressure, gps, slam, px4)
    source_priority: ["slam", "pressure", "gps"]  # fallback order when the source times out (names from sensor_source's choices, no repeats) (pressure, gps, slam, px4)
    pressure_topic: "sensors/pressure"  # FluidPressure topic [read-only]
    gps_topic: "sensors/gps"  # NavSatFix topic [read-only]
    gps_velocity_topic: "sensors/gps/velocity"  # GPS vertical velocity (geometry_msgs/TwistStamped, twist.linear.z up, stamped as the fix) [read-only]
    slam_topic: "slam/pose"  # SLAM pose topic [read-only]
    slam_msg_type: "pose"  # message type on slam_topic: geometry_msgs/PoseStamped, nav_msgs/Odometry or geometry_msgs/PoseWithCovarianceStamped (the last two: a positive pose covariance[14] is that sample's variance) (pose, odometry, pose_with_covariance) [read-only]
    px4_topic: "px4/altitude"  # PX4 altitude topic (geometry_msgs/PoseWithCovarianceStamped, as px4_bridge publishes: z up, covariance[14] = epv^2, stamp = PX4's sample time) [read-only]
    px4_state_topic: "px4/state"  # PX4's state from px4_bridge (std_msgs/Float64MultiArray [engaged, armed, landed, nav_state, thrust_flown]): while PX4 does not fly the commands the estimator holds (no integration, no phase change; '' = off) [read-only]
    px4_state_timeout_s: 0.5  # px4_state_topic silent this long after it has spoken: held (the bridge is gone) [s]
    reference_pressure_pa: 0.0  # pressure at altitude 0 (0 = first sample, else within the valid pressures from 1000 Pa) [Pa] [read-only]
    gps_home_samples: 10  # GPS fixes averaged for the home altitude [read-only]
    gate_sigma: 6.0  # innovation gate, multiples of the innovation std
    gate_max_consecutive: 10  # gated samples in a row that mark a source faulted
    max_measurement_age_s: 0.5  # older stamps are rejected [s]
    future_tolerance_s: 0.05  # stamps this far ahead are accepted [s]
    recovery_s: 1.0  # requested source must deliver this long before it takes over again after a fallback [s]
    min_switch_samples: 10  # a planned switch waits until the new source's offset has this many samples (fused: a source faulted in flight is the height reference again after this many samples since its re-anchoring)
    min_altitude_m: 0.0  # lowest setpoint (below max_altitude_m) [m above start]
    max_altitude_m: 100.0  # highest setpoint [m above start]
    max_climb_rate_mps: 0.0  # climb rate limit (estimator ltr: of the setpoint, 0 = none; fused: of the trajectory, which cruises at (1 - rate_margin) of it, 0 = the trajectory's default 1.5 m/s; set in flight: from the next tick) [m/s]
    failsafe_margin: 0.01  # no source: thrust u_trim - margin (slow descent)
    failsafe_ramp_s: 2.0  # ltr: ramp time into the failsafe thrust [s]
    failsafe_descent_mps: 0.5  # ltr: descent rate held on the dead-reckoned velocity with no source (the fused estimator holds the altitude) [m/s]
    failsafe_dead_reckoning_s: 3.0  # no source: how long the dead-reckoned velocity is trusted [s]
    gate_settle_s: 1.0  # ltr: no innovation gating this long after a re-synchronisation [s]
    reference_time_constant_s: -1.0  # setpoint prefilter time constant (0 = the paper's plain feed-forward, -1 = the gains file's, which `design --search` may set; nothing between -1 and 0) [s] [read-only]
    u_min: 0.0  # lowest thrust command (below u_max) [read-only]
    u_max: 1.0  # highest thrust command [read-only]
    estimate_rate_hz: 50.0  # altitude_estimate / controller_state rate [Hz] [read-only]
    diagnostics_rate_hz: 2.0  # /diagnostics rate [Hz] [read-only]
    frame_prefix: ""  # prepended to every frame id the node publishes (several vehicles: 'uav1/') [read-only]
    frame_id: "odom"  # frame_id of altitude_estimate (its pose's frame) [read-only]
    child_frame_id: "base_link"  # the vehicle's frame: child_frame_id of altitude_estimate, whose twist is in it (the estimate's orientation is the identity, so its axes are frame_id's: twist.linear.z is the vertical rate; name a gravity-aligned frame of the vehicle if its base_link tilts in tf), and thrust_setpoint's frame [read-only]
    estimator: "fused"  # fused (every healthy source in one filter, sensor_source = the height reference) or ltr (the paper's observer on the active source) (fused, ltr) [read-only]
    force_noise_n: 0.05  # fused: calm-air white force noise on the vertical motion with a precise source (SLAM, px4) healthy [N s^0.5] [read-only]
    disturbance_rw_n: 0.03  # fused: calm-air random walk of the disturbance (trim) state with a precise source healthy [N/s^0.5] [read-only]
    barometer_force_noise_n: 0.05  # fused: calm-air white force noise with the barometer the most precise healthy source [N s^0.5] [read-only]
    barometer_disturbance_rw_n: 0.03  # fused: calm-air disturbance random walk with the barometer the most precise healthy source [N/s^0.5] [read-only]
    fast_force_noise_n: 0.5  # fused: the adaptation's fastest white force noise (a gust: the precise and the barometer classes) [N s^0.5] [read-only]
    fast_disturbance_rw_n: 1.0  # fused: the adaptation's fastest disturbance random walk (the stiffer, the smaller a gust's peak and the noisier the command in it) [N/s^0.5] [read-only]
    thrust_noise_n: 0.3  # fused: white noise on the thrust lag [N s^0.5] [read-only]
    drag_uncertainty_n_s_per_m: 0.25  # fused: drag uncertainty; in a manoeuvre the disturbance's random walk grows by it times the planned acceleration [N s/m] [read-only]
    gps_only_disturbance_rw_n: 0.03  # fused: disturbance random walk while GPS is the only source (not adapted) [N/s^0.5] [read-only]
    gps_only_force_noise_n: 0.1  # fused: white force noise while GPS is the only source (not adapted) [N s^0.5] [read-only]
    precise_position_weight: 30.0  # fused: LQR position weight q_z flown with a precise source healthy (0: the gains' own; stiffer: a gust's peak falls, the command's noise grows; docs/nodes.md) [read-only]
    barometer_position_weight: 0.0  # fused: the same with the barometer the most precise healthy source [read-only]
    adaptation: true  # fused: adapt the force model to the innovations (calm air quiet, fast in a gust); false: the calm setting always [read-only]
    adaptation_threshold: 4.5  # fused: innovation evidence (in sigmas of its own noise) above which the force model leaves the calm setting [read-only]
    adaptation_full: 6.0  # fused: evidence at which the fastest setting is flown [read-only]
    adaptation_release_s: 1.5  # fused: time constant of the return to the calm setting once the evidence is gone [s] [read-only]
    height_reset_s: 0.5  # fused: a height reference failing the gate this long with no source to contradict it is reset to (EKF2's reset after a sustained failure) [s] [read-only]
    frame_samples: 10  # fused: reference samples averaged on the ground before take-off (frame zero) [read-only]
    initial_altitude_m: 0.0  # fused: start in the air at this altitude (0 = on the ground) [m] [read-only]
    max_descent_rate_mps: 1.0  # fused: trajectory descent rate [m/s] [read-only]
    max_accel_mps2: 3.0  # fused: trajectory acceleration limit [m/s^2] [read-only]
    max_jerk_mps3: 15.0  # fused: trajectory jerk limit [m/s^3] [read-only]
    brake_fraction: 0.0  # fused: 0 = the trajectory approaches a setpoint on its linear law (a slow tail); > 0 = on a braking curve at this fraction of max_accel_mps2 (a 2 m take-off within 5 cm in 2.7-3.5 s with a precise source instead of 5-6 s, at the cost of commands at the in-flight limit on the heaviest corners; docs/nodes.md) [read-only]
    rate_margin: 0.2  # fused: the trajectory cruises at (1 - rate_margin) of its climb rate limit (max_climb_rate_mps, 1.5 m/s when that is 0: 1.2 m/s by default) and of max_descent_rate_mps (0.8 m/s by default; Table 1's slow motors overshoot the reference's rate by up to 20 %) [read-only]
    idle_thrust: 0.1  # fused: command on the ground (spool-up idle) [read-only]
    min_flight_thrust: 0.12  # fused: lowest command in flight (attitude authority) [read-only]
    max_flight_thrust: 0.9  # fused: highest command in flight (attitude headroom) [read-only]
    takeoff_altitude_m: 0.1  # fused: a setpoint above this takes off, at or below it lands [m] [read-only]
    spool_time_s: 0.5  # fused: spool-up ramp before the take-off climb [s] [read-only]
    landing_rate_mps: 0.7  # fused: descent rate of a landing [m/s] [read-only]
    touchdown_s: 0.3  # fused: time the touchdown conditions must hold [s] [read-only]
    takeoff_frame_std_m: 0.25  # fused: with GPS alone a take-off waits on the ground until the GPS home (the frame zero) is known to this std (beside frame_samples) [m] [read-only]
    takeoff_frame_wait_s: 10.0  # fused: longest such wait (then it takes off in the frame it has) [s] [read-only]
    takeoff_accel_mps2: 1.5  # fused: the take-off climb's acceleration limit (at most max_accel_mps2), while the trim is learnt at lift-off [m/s^2] [read-only]
    rolloff_hz: 10.0  # fused: corner of the command roll-off inside the loop (0 = none) [Hz] [read-only]
    tracking_leash_m: 0.015  # fused: farthest the reference runs ahead of or behind the estimate while it moves (at least 3 sigma of the estimate) [m] [read-only]
    hover_leash_m: 0.05  # fused: the same with the reference at rest (in hover) [m] [read-only]
    pressure:
      rate_hz: 50.0  # pressure sample rate the observer assumes (fused: pressure's and slam's only, in the variance floor of the force model when the adaptation rises in a gust) [Hz]
      noise_std_m: 0.05  # pressure altitude noise std; a sample whose message carries a positive variance (FluidPressure variance, NavSatFix position_covariance[8] of a known type, a pose covariance[14]) is weighed with that instead by the fused estimator (the LTR observer's gains are fixed per source: it uses this) [m]
      input_noise_scale: 1.0e-05  # ltr: pressure observer LTR input-noise weight (1 = full recovery)
      timeout_s: 0.2  # pressure timeout -> fallback [s]
      offset_time_constant_s: 2.0  # ltr: pressure offset averaging window for bumpless switching [s]
      integrate_estimate: false  # ltr: pressure integrator on r - z_hat instead of r - y (for a noisy source)
      bias_rw_m_per_sqrt_s: 0.002  # fused: pressure bias random walk [m/s^0.5] [read-only]
      latency_s: 0.0  # fused: pressure latency assumed for unstamped samples [s] [read-only]
      freeze_samples: 0  # pressure: identical values in a row that mean a stuck sensor (0 = off, else >= 2)
    gps:
      rate_hz: 5.0  # ltr: gps sample rate the observer assumes (fused: pressure's and slam's only, in the variance floor of the force model when the adaptation rises in a gust) [Hz]
      noise_std_m: 1.0  # gps altitude noise std; a sample whose message carries a positive variance (FluidPressure variance, NavSatFix position_covariance[8] of a known type, a pose covariance[14]) is weighed with that instead by the fused estimator (the LTR observer's gains are fixed per source: it uses this) [m]
      input_noise_scale: 1.0e-07  # ltr: gps observer LTR input-noise weight (1 = full recovery)
      velocity_noise_std_mps: 0.1  # fused: noise of the GPS vertical velocity (gps_velocity_topic; 0 = not fused) [m/s] [read-only]
      timeout_s: 1.0  # gps timeout -> fallback [s]
      offset_time_constant_s: 60.0  # ltr: gps offset averaging window for bumpless switching [s]
      integrate_estimate: true  # ltr: gps integrator on r - z_hat instead of r - y (for a noisy source)
      bias_rw_m_per_sqrt_s: 0.005  # fused: gps bias random walk [m/s^0.5] [read-only]
      latency_s: 0.1  # fused: gps latency assumed for unstamped samples [s] [read-only]
      freeze_samples: 5  # gps: identical values in a row that mean a stuck sensor (0 = off, else >= 2)
    slam:
      rate_hz: 30.0  # slam sample rate the observer assumes (fused: pressure's and slam's only, in the variance floor of the force model when the adaptation rises in a gust) [Hz]
      noise_std_m: 0.01  # slam altitude noise std; a sample whose message carries a positive variance (FluidPressure variance, NavSatFix position_covariance[8] of a known type, a pose covariance[14]) is weighed with that instead by the fused estimator (the LTR observer's gains are fixed per source: it uses this) [m]
      input_noise_scale: 1.0e-05  # ltr: slam observer LTR input-noise weight (1 = full recovery)
      timeout_s: 0.3  # slam timeout -> fallback [s]
      offset_time_constant_s: 2.0  # ltr: slam offset averaging window for bumpless switching [s]
      integrate_estimate: false  # ltr: slam integrator on r - z_hat instead of r - y (for a noisy source)
      bias_rw_m_per_sqrt_s: 0.0001  # fused: slam bias random walk [m/s^0.5] [read-only]
      latency_s: 0.03  # fused: slam latency assumed for unstamped samples [s] [read-only]
      freeze_samples: 10  # slam: identical values in a row that mean a stuck sensor (0 = off, else >= 2)
    px4:
      rate_hz: 50.0  # ltr: px4 sample rate the observer assumes (fused: pressure's and slam's only, in the variance floor of the force model when the adaptation rises in a gust) [Hz]
      noise_std_m: 0.01  # px4 altitude noise std; a sample whose message carries a positive variance (FluidPressure variance, NavSatFix position_covariance[8] of a known type, a pose covariance[14]) is weighed with that instead by the fused estimator (the LTR observer's gains are fixed per source: it uses this) [m]
      input_noise_scale: 1.0e-05  # ltr: px4 observer LTR input-noise weight (1 = full recovery)
      timeout_s: 0.3  # px4 timeout -> fallback [s]
      offset_time_constant_s: 2.0  # ltr: px4 offset averaging window for bumpless switching [s]
      integrate_estimate: false  # ltr: px4 integrator on r - z_hat instead of r - y (for a noisy source)
      bias_rw_m_per_sqrt_s: 0.0001  # fused: px4 bias random walk [m/s^0.5] [read-only]
      latency_s: 0.0  # fused: px4 latency assumed for unstamped samples [s] [read-only]
      freeze_samples: 10  # px4: identical values in a row that mean a stuck sensor (0 = off, else >= 2)
