# expect: 4:3 -
lane_changes:
  - target_lane: 1
  chdvs: {FHDV1: {cooperation: active}
