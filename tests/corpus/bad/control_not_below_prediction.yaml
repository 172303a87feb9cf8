# expect: 4:20 timing.control_horizon
timing:
  prediction_horizon: 5
  control_horizon: 5
lane_changes:
  - target_lane: 1
