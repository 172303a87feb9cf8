# expect: 5:23 sweep.report[1]
lane_changes:
  - target_lane: 1
sweep:
  report: [completed, sucess, total_time]
