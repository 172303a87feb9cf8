# expect: 5:5 lane_changes[1]
lane_changes:
  - target_lane: 1
    chdvs: {FHDV1: {cooperation: active}}
  - chdvs:
      PHDV1: {cooperation: active}
