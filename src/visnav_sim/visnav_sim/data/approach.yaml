# The reference scenario of SPEC §7 (the seed's Chapter VI): a 60 s approach from
# (-50, 30, 30) m to the origin in front of 8 beacons, look-at attitude with a
# 20/10/5 deg roll/pitch/yaw perturbation scaled by sin(pi t / 60 s).
name: approach
duration: 60.0
frames: {target: visnav_target, sensor: visnav_sensor}
beacons:
  ids: [1, 2, 3, 4, 5, 6, 7, 8]
  positions:
    - [2.0, 1.0, 1.0]
    - [2.0, -1.0, 1.0]
    - [2.0, -1.0, -1.0]
    - [2.0, 1.0, -1.0]
    - [3.0, 0.5, 0.0]
    - [3.0, -0.5, 0.0]
    - [3.0, 0.0, 0.6]
    - [3.0, 0.0, -0.6]
  emission_axis: [-1.0, 0.0, 0.0]     # LED arrays face the approach corridor (-x)
sensor:
  focal_length: 0.01                  # m
  fov_half_angle_deg: 45.0
  epoch_rate: 100.0                   # Hz
  multiplex_slot: 0.001               # s per beacon (seed §2.3)
  noise: {model: constant, sigma_image: 2.0e-5}   # m per axis -> 2e-3 rad
trajectory:
  type: min_jerk
  p0: [-50.0, 30.0, 30.0]
  pe: [0.0, 0.0, 0.0]
  duration: 60.0
attitude:
  base: {type: look_at, point: centroid, up: [0.0, 0.0, 1.0]}
  perturbation: {type: sine_euler, roll_deg: 20.0, pitch_deg: 10.0, yaw_deg: 5.0, duration: 60.0}
imu:                                  # the seed's Table 6
  rate: 100.0
  accel:
    white_sigma: [1.0e-3, 1.0e-3, 1.0e-3]            # m/s^2
    bias_amplitude: [0.3, 0.3, 0.3]                   # m/s^2
    bias_frequency: [0.01, 0.005, 0.01]               # rad/s: cos(t/100), cos(t/200), sin(t/100)
    bias_phase_deg: [90.0, 90.0, 0.0]
    bias_walk_sigma: [1.0e-8, 1.0e-8, 1.0e-8]         # m/s^2 per sqrt(s)
  gyro:
    white_sigma_deg_s: [8.0e-3, 1.0e-3, 1.0e-3]
    bias_amplitude_deg_s: [2.0, 2.0, 2.0]
    bias_frequency: [0.01, 0.005, 0.01]               # sin(t/100), sin(t/200), cos(t/100)
    bias_phase_deg: [0.0, 0.0, 90.0]
    bias_walk_sigma_deg_s: [1.0e-8, 1.0e-8, 1.0e-8]
dropouts:                             # SPEC §7, for the IMU runs
  - {range: 37.0, duration: 1.0, visible: [1, 3]}
  - {range: 18.0, duration: 1.0, visible: []}
gravity: [0.0, 0.0, 0.0]
psd:                                  # the true distortion the calibration has to learn
  full_scale: 0.7                     # ideal |v| at the 45 deg field-of-view edge
  offset: [0.0004, 0.0517]            # optical centre in voltage space (seed §3.1)
  fisheye: 0.6
  radial: [-0.06, -0.03]
  gain: [1.0, 0.97]
  cross_coupling: [0.05, -0.035]      # axis coupling the traditional model cannot express
  ripples:
    # localized defects in the central region (seed §3.4): Gaussian bumps of 1-sigma
    # 0.045 (FWHM 0.106, about one 12 x 12 local cell), too narrow for a 25th-order
    # global map; zero wavenumber and phase pi/2 make the envelope the whole term
    - {axis: y, amplitude: 0.016, centre: [0.08, 0.12], width: 0.045, phase: 1.5707963267948966}
    - {axis: z, amplitude: -0.016, centre: [-0.1, 0.03], width: 0.045, phase: 1.5707963267948966}
    - {axis: y, amplitude: -0.0128, centre: [-0.14, -0.12], width: 0.045, phase: 1.5707963267948966}
    - {axis: z, amplitude: 0.0128, centre: [0.15, -0.09], width: 0.045, phase: 1.5707963267948966}
    # intermediate scale: only orders above about 20 resolve it (seed Figures 18-19)
    - {axis: y, amplitude: 0.003, wavenumber: [30.0, 10.0], phase: 0.2}
    - {axis: z, amplitude: 0.003, wavenumber: [-9.0, 31.0], phase: 1.3}
  sigma_center: 5.3e-4                # one-sample noise floor near 1 part in 1000 of the field
  sigma_edge_ratio: 3.0
energy:
  saturation_range: 80.0              # m: full power saturates on-axis at 80 m
  emission_exponent: 1.0
  incidence_exponent: 1.0
  ambient: 0.02
  target_level: 0.7
  detect_threshold: 0.01
  min_power: 1.0e-4
  terminal_full_scale: 10.0           # V
