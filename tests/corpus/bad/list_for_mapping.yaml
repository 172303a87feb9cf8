# expect: 5:3 timing
lane_changes:
  - target_lane: 1
timing:
  - step: 0.2 s
  - prediction_horizon: 5
