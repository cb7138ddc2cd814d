# Station keeping (hold.yaml): the IMU EKF's bias noise q_accel_bias x q_gyro_bias, and
# the zero-acceleration EKF's q_velocity with q_rate in the shipped ratio (6e-3); the
# shipped parameters ({}) and GLSDC are the references of the report's settings table.
name: sweep-hold
kind: open_loop
scenarios: [hold]
modes: [glsdc, ekf, ekf_imu]
seeds: {first: 0, count: 5}
settings:
  - {}
  - {q_velocity: 1.0e-5, q_rate: 6.0e-08}
  - {q_velocity: 2.0e-5, q_rate: 1.2e-07}
  - {q_velocity: 5.0e-5, q_rate: 3.0e-07}
  - {q_velocity: 1.0e-4, q_rate: 6.0e-07}
  - {q_velocity: 1.0e-3, q_rate: 6.0e-06}
  - {q_velocity: 1.0e-2, q_rate: 6.0e-05}
grid:
  q_accel_bias: [1.0e-6, 3.0e-6, 1.0e-5, 3.0e-5, 1.0e-4]
  q_gyro_bias: [1.0e-8, 1.0e-7, 1.0e-6]
