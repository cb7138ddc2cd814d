# Closed-loop docking (SPEC §8, issue 18): the approach start of SPEC §7, a commanded
# chaser, the port at the centre of the beacons' front face. The sensor models
# (beacons, sensor, PSD, energy, Table 6 IMU) are those of the approach scenario.
name: dock
base: approach
duration: 180.0                       # s, longest run (ends without contact)
start_time_ns: 0
inner_step: 0.001                     # s, fixed integration step
chaser:
  mass: 100.0                         # kg
  inertia: [20.0, 20.0, 20.0]         # kg m^2, principal
  accel_limit: [0.2, 0.2, 0.2]        # m/s^2 per body axis
  angular_accel_limit_deg: [10.0, 10.0, 10.0]   # deg/s^2 per body axis
  actuator_delay: 0.05                # s, receipt -> effect
  force_noise: [0.01, 0.01, 0.01]     # N, 1-sigma per inner step
  torque_noise: [0.001, 0.001, 0.001] # N m, 1-sigma per inner step
  velocity_time_constant: 1.0         # s, cmd_vel inner loop
  command_timeout: 0.5                # s without a new command -> zero
  # no sensor_offset: the body frame is visnav_sensor (SPEC §8)
  probe: {position: [2.0, 0.0, 0.0], axis: [1.0, 0.0, 0.0]}   # 2 m ahead on the boresight
target:
  spin_rate_deg: [0.0, 0.0, 0.0]      # deg/s
  spin_center: centroid
  port: {position: [2.0, 0.0, 0.0], axis: [-1.0, 0.0, 0.0]}   # front face, facing -x
envelope:                             # a typical mechanism's capture range
  lateral_miss: 0.05                  # m
  closing_speed: 0.05                 # m/s
  misalignment_deg: 3.0
initial:
  position: [-50.0, 30.0, 30.0]       # sensor, target frame (66 m from the centroid)
  velocity: [0.0, 0.0, 0.0]
  attitude: {type: look_at, point: centroid, up: [0.0, 0.0, 1.0]}
  rate_deg: [0.0, 0.0, 0.0]
dropouts:                             # SPEC §7, triggered by range
  - {range: 37.0, duration: 1.0, visible: [1, 3]}
  - {range: 18.0, duration: 1.0, visible: []}
faults: []
