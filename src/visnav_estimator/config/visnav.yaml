# VisNav robot parameter file: one section per node of `visnav.launch.py` (namespace
# /visnav). Used as
#
#   ros2 launch visnav_estimator visnav.launch.py [params_file:=FILE] [record:=DIR]
#   estimator_node --ros-args -r __ns:=/visnav --params-file visnav.yaml
#   visnav-estimate --bag IN --out OUT --params visnav.yaml
#
# Section keys: rcl matches a section against the node's fully qualified name, so a node
# started under /visnav ignores a plain `estimator_node:` key without a word. The keys
# below are `/**/<node name>`: they match the node in any namespace (and
# EstimatorConfig.from_ros_yaml, which visnav-estimate uses, reads them too).

/**/sim_node:
  ros__parameters:
    scenario: approach            # SPEC §7 reference approach (60 s)
    seed: 0
    rate_factor: 1.0              # real time; stamps = node clock at start + scenario time
    duration: 0.0                 # s; 0 keeps the scenario's own
    loop: false                   # the node exits 0 at the end of the scenario
    start_time_ns: 0              # ns, ROS time of scenario time 0 (integer, exact)
    target_frame: visnav_target
    sensor_frame: visnav_sensor
    wait_for_subscribers: 1       # start once the estimator subscribes to los and imu

/**/estimator_node:
  ros__parameters:
    mode: ekf_imu                 # glsdc | ekf | ekf_imu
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
    # Filter start (eq. 6.1 / 6.3) and process noise (see visnav_estimator.config).
    initial_covariance: 10.0    # (m/s)^2, (rad/s)^2: velocity and rate prior
    initial_accel_bias_std: 0.5   # m/s^2
    initial_gyro_bias_std: 0.05   # rad/s
    q_velocity: 5.5e-3            # m^2/s^3
    q_rate: 1.0e-5                # rad^2/s^3
    # IMU (Table 6 at 100 Hz): density = per-sample sigma * sqrt(0.01 s).
    accel_noise: [1.0e-4, 1.0e-4, 1.0e-4]            # m/s^2/sqrt(Hz)
    gyro_noise: [1.3963e-5, 1.7453e-6, 1.7453e-6]    # rad/s/sqrt(Hz)
    q_accel_bias: 2.0e-5          # m^2/s^5
    q_gyro_bias: 3.5e-7           # rad^2/s^3
    outlier_gate: 0.99999         # chi-square probability, 2 dof per beacon
    divergence_epochs: 50
    max_position_std: 1000.0      # m
    max_coast_time: 5.0           # s
    # Time jumps (defaults and reasons: docs/parameters.md).
    time_jump_back: 1.0           # s; a stamp further back resets the estimator
    max_stamp_jump: 5.0           # s; a stamp further ahead is held until confirmed
    future_confirm: 3             # consistent inputs that confirm a far-ahead time base
    max_clock_ahead: 1.0          # s, ahead of /clock under use_sim_time; 0 disables
    # IMU plausibility: 2x the full scale of a +-2 g, +-100 deg/s tactical IMU.
    accel_range: 39.2266          # m/s^2
    gyro_range: 3.4907            # rad/s
    accel_max_step: 19.6133       # m/s^2 between two samples
    gyro_max_step: 1.7453         # rad/s between two samples
    imu_fault_run: 5              # rejected samples in a row -> IMU fault (GLSDC poses)
    imu_recover_time: 0.1         # s of good samples before the IMU filter restarts
    max_los_points: 1024          # a larger los set is rejected before decoding
    imu_topic: imu                # relative: /visnav/imu
    los_topic: los                # relative: /visnav/los
    measurement_qos: reliable     # reliable | sensor_data
    record_path: ""               # the recorder_node records; "" = no second recording

/**/recorder_node:
  ros__parameters:
    # Full names (SPEC §2): the measurements, the truth and every estimator output.
    topics: [/visnav/los, /visnav/imu, /visnav/truth/odom, /visnav/pose, /visnav/twist,
             /visnav/odom, /visnav/pose_cov, /visnav/glsdc/pose, /diagnostics]
    # Bag directory to create (rosbag2 MCAP). It must not exist: the recorder refuses to
    # overwrite a bag and exits 2, so move the previous run away or pass record:=DIR to
    # the launch file, which overrides this value.
    output: /tmp/visnav_record
    qos: reliable
