# expect: 7:32 sweep.grid.timing.prediction_horizon
# Np is a number of steps: 5, 5.5, 6 are not all integers.
lane_changes:
  - target_lane: 1
sweep:
  grid:
    timing.prediction_horizon: {from: 5, to: 6, num: 3}
