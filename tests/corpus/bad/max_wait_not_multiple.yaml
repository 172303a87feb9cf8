# expect: 4:13 timing.max_wait
timing:
  step: 200 ms
  max_wait: 1.1 s
  max_time: 20 s
lane_changes:
  - target_lane: 1
