# expect: 5:13 timing.max_time
timing:
  step: 0.2 s
  max_wait: 6 s
  max_time: 6 s
lane_changes:
  - target_lane: 1
