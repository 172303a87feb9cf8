# expect: 5:15 traffic.speed_mean
lane_changes:
  - target_lane: 1
traffic:
  speed_mean: .nan
