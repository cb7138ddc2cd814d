# Monte Carlo of the reference approach (SPEC §7): GLSDC and both filters over many
# seeds, the shipped approach.yaml parameters. The report gives Table 7 per range band
# with 95 % intervals over the seeds and the NEES of both filters against its interval.
#   visnav-campaign run approach_mc.yaml --out bags/approach_mc --seeds 1000 --report
name: approach-mc
kind: open_loop
scenarios: [approach]
modes: [glsdc, ekf, ekf_imu]
seeds: {first: 0, count: 20}
statistics: {t_min: 5.0, bias_time: 40.0}
