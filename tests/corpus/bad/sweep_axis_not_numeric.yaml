# expect: 6:5 sweep.grid.traffic.headway.policy
lane_changes:
  - target_lane: 1
sweep:
  grid:
    traffic.headway.policy: [1, 2]
