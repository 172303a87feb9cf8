# expect: 6:44 sweep.grid.traffic.speed_mean.to
lane_changes:
  - target_lane: 1
sweep:
  grid:
    traffic.speed_mean: {from: 45 mph, to: 80 m, step: 5 mph}
