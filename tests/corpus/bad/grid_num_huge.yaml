# expect: 7:57 sweep.grid.traffic.speed_mean.num
# A billion grid values would exhaust memory before anything runs.
lane_changes:
  - target_lane: 1
sweep:
  grid:
    traffic.speed_mean: {from: 45 mph, to: 80 mph, num: 1000000000}
