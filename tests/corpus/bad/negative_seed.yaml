# expect: 6:9 traffic.seed
lane_changes:
  - target_lane: 1
traffic:
  speed_mean: 65 mph
  seed: -3
