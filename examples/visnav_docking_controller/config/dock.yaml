# The reference docking controller for visnav_sim's `dock` scenario (SPEC §8): the port at
# the centre of the beacons' front face, the probe 2 m ahead on the sensor's boresight.
# Used by `ros2 run visnav_docking_controller docking_controller --ros-args --params-file`
# and, through visnav_docking_controller.params.load_config, by the offline tests.
/**/docking_controller:
  ros__parameters:
    # Geometry (target frame visnav_target; body frame = the odometry's child frame).
    port_position: [2.0, 0.0, 0.0]    # m
    port_axis: [-1.0, 0.0, 0.0]       # out of the port, toward the approaching chaser
    probe_offset: [2.0, 0.0, 0.0]     # m, body frame
    probe_axis: [1.0, 0.0, 0.0]       # body frame, into the port at contact
    command_kind: accel               # cmd_accel (AccelStamped); vel: cmd_vel (Twist)
    body_frame: visnav_sensor
    # Staging point on the docking axis and the approach to it.
    staging_distance: 5.0             # m
    approach_speed: 2.0               # m/s
    brake_accel: 0.08                 # m/s^2 (the plant has 0.2 per axis)
    max_accel: 0.15                   # m/s^2, command limit (norm)
    # Final approach: closing-speed profile sqrt(v_c^2 + 2 a (d - d_creep)), capped.
    final_speed: 0.3                  # m/s
    final_decel: 0.01                 # m/s^2
    contact_speed: 0.02               # m/s at the port plane (envelope: 0.05)
    creep_distance: 0.1               # m flown at contact_speed
    # Corridor: r(d) = r_min + d tan(half angle); hold when 3 sigma leaves it.
    corridor_half_angle_deg: 10.0
    corridor_min_radius: 0.03         # m
    corridor_sigma: 3.0
    # Trust, hold, retry, time-outs.
    max_velocity_std: 0.05            # m/s at the port ...
    velocity_std_per_m: 0.005         # ... plus this per m of distance (0.38 m/s at 66 m)
    odom_timeout: 0.5                 # s
    lock_lost_time: 1.0               # s without an update in a final-approach hold: retreat
    hold_timeout: 20.0                # s
    max_retries: 3
    staging_timeout: 150.0            # s
    dock_timeout: 300.0               # s
