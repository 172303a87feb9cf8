# expect: 3:9 timing.step
timing:
  step: -0.2 s
lane_changes:
  - target_lane: 1
