# expect: 8:5 sweep.grid.traffic.speed_mena
lane_changes:
  - target_lane: 1
sweep:
  samples: 10
  grid:
    traffic.speed_std: [1 mph, 2 mph]
    traffic.speed_mena: {from: 45 mph, to: 80 mph, step: 5 mph}
