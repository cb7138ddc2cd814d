# driver_node parameters (ros2 run visnav_driver driver_node --ros-args --params-file driver.yaml)
# Units: m, s, fractions of saturation / of the beacons' maximum power.
driver_node:
  ros__parameters:
    port: /tmp/visnav_sensor          # the sensor (or sensor_emulator's symlink)
    baud: 460800                      # docs/serial_protocol.md §6: fits 8 beacons at 100 Hz
    calibration_file: ""              # empty: the ideal linear map of eq. 3.5-3.6
    focal_length: 0.01
    voltage_scale: 0.014285714285714285   # f tan(45°) / 0.7 m per unit voltage
    voltage_offset: [0.0, 0.0]
    beacon_ids: [1, 2, 3, 4, 5, 6, 7, 8]
    power_control: true
    set_point: 0.75                   # seed §2.4: ~25 % below saturation
    power_step: 0.01                  # seed §2.4.1: 1 % per measurement
    power_deadband: 0.01
    initial_power: 0.0                # 0: keep the sensor's powers
    stamp_source: host
    sensor_frame: visnav_sensor
    target_frame: visnav_target
    los_topic: los
    measurement_qos: reliable
    diagnostics_period: 1.0
    reconnect_max_delay: 0.5
    autostart: true
