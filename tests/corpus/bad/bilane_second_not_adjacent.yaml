# expect: 9:18 lane_changes[1].target_lane
# Lane 0 -> 1 is fine; 1 -> 3 skips lane 2.
road:
  lanes: 4
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV1: {cooperation: active}
  - target_lane: 3
