# expect: 4:12 lane_changes[0].chdvs
lane_changes: &changes
  - target_lane: 1
    chdvs: *changes
