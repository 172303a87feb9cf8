# expect: 3:24 controller.abort_on_infeasible
controller:
  abort_on_infeasible: yes
lane_changes:
  - target_lane: 1
