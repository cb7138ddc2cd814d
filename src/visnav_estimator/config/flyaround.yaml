# VisNav estimator parameters for the `flyaround` scenario (a 90 deg arc at 10 m around
# the beacon centroid at 10 deg/s, 9 s). Identical to approach.yaml but for the
# zero-acceleration model's velocity noise: the arc's centripetal acceleration, a steady
# 0.30 m/s^2, is three times the approach's peak, and approach.yaml's 5.5e-3 leaves that
# filter optimistic here (NEES 8.1 for 6 dof over 40 seeds); 1.2e-2 gives 5.86 and 5.97
# on two sets of 40 seeds. Used by `--params-file` / `visnav-estimate --params`, and by
# campaigns and benchmarks on `flyaround`.
/**/estimator_node:   # any namespace (the demo and launch file use /visnav)
  ros__parameters:
    mode: ekf_imu
    target_frame: visnav_target
    sensor_frame: visnav_sensor
    # Eight beacons in a 1 x 2 x 2 m volume, target frame, m (SPEC §7).
    beacon_ids: [1, 2, 3, 4, 5, 6, 7, 8]
    beacon_positions: [2.0, 1.0, 1.0,   2.0, -1.0, 1.0,   2.0, -1.0, -1.0,   2.0, 1.0, -1.0,
                       3.0, 0.5, 0.0,   3.0, -0.5, 0.0,   3.0, 0.0, 0.6,     3.0, 0.0, -0.6]
    focal_length: 0.01            # m
    default_sigma: 0.002          # rad, 2.0e-5 m image-plane noise / f
    gravity: [0.0, 0.0, 0.0]      # m/s^2, target frame (space)
    # GLSDC (seed Figure 28, eq. 4.40).
    max_iterations: 20
    tolerance: 2.5               # eps of eq. 4.40: relative change of J < eps/||W|| = 1e-5
    max_condition_number: 1.0e10
    # EKF start (eq. 6.1 / 6.3) and process noise, tuned for a consistent NEES over 200
    # seeds (ekf 6.08, ekf_imu 6.08 for 6 dof; see visnav_estimator.config). The seed's
    # velocity prior of 1e3 (31 m/s) lets the zero-acceleration filter run away along the
    # weak lateral direction when GLSDC starts it metres off at 67 m (NEES 1e5 for
    # seconds); eq. 6.2's 1e-5 / 1e-3 lag the approach's 0.1 m/s^2 accelerations.
    initial_covariance: 10.0    # (m/s)^2, (rad/s)^2: velocity and rate prior
    initial_accel_bias_std: 0.5   # m/s^2, bias prior of the IMU filter
    initial_gyro_bias_std: 0.05   # rad/s
    q_velocity: 1.2e-2            # m^2/s^3 (approach.yaml: 5.5e-3)
    q_rate: 1.0e-5                # rad^2/s^3
    # IMU (Table 6 at 100 Hz): density = per-sample sigma * sqrt(0.01 s).
    accel_noise: [1.0e-4, 1.0e-4, 1.0e-4]            # m/s^2/sqrt(Hz)
    gyro_noise: [1.3963e-5, 1.7453e-6, 1.7453e-6]    # rad/s/sqrt(Hz)
    # Bias random walks that follow Table 6's sinusoidal bias drift (eq. 6.4: 1e-4).
    q_accel_bias: 2.0e-5          # m^2/s^5
    q_gyro_bias: 3.5e-7           # rad^2/s^3
    outlier_gate: 0.99999         # chi-square probability, 2 dof per beacon
    divergence_epochs: 50
    max_position_std: 1000.0      # m
    max_coast_time: 5.0           # s
    imu_topic: imu
    los_topic: los
    measurement_qos: reliable
    record_path: ""
