# Monte Carlo of the docking closed loop (SPEC §8, issue 18): the dock scenario (66 m
# start, the SPEC §7 dropouts), the reference controller with the example package's
# parameters, navigation by ekf_imu against ideal navigation (truth). The report gives
# the success rate with its Wilson 95 % interval, histograms of the contact conditions
# and the miss scatter in the port plane with its 95 % ellipse.
#   visnav-campaign run dock_mc.yaml --out bags/dock_mc --report
name: dock-mc
kind: closed_loop
scenarios: [dock]
modes: [ekf_imu, truth]
seeds: {first: 0, count: 20}
options:
  controller: reference          # or package.module:factory, factory(params) -> controller
  # controller_params: my_dock.yaml   # default: the example package's config/dock.yaml
