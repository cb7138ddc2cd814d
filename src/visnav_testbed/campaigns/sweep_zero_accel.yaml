# Zero-acceleration EKF process noise, q_velocity x q_rate, on the approach, the
# flyaround (same parameters) and the waypoints template (a maneuvering path); GLSDC
# runs beside it so the report's settings table gives EKF RMS / GLSDC RMS per band
# (target <= 0.2) and the NEES of every setting.
name: sweep-zero-accel
kind: open_loop
scenarios: [approach, flyaround, waypoints]
modes: [glsdc, ekf]
seeds: {first: 0, count: 5}
settings:
  - {q_velocity: 1.0e-4, q_rate: 1.0e-6}
  - {q_velocity: 3.0e-4, q_rate: 3.0e-6}
grid:
  q_velocity: [1.0e-3, 3.0e-3, 1.0e-2, 3.0e-2]
  q_rate: [1.0e-5, 3.0e-5, 1.0e-4, 3.0e-4]
