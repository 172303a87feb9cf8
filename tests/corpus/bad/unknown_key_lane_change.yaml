# expect: 5:5 lane_changes[0].chdv
# hint: did you mean 'chdvs'?
lane_changes:
  - target_lane: 1
    chdv:
      FHDV1: {cooperation: active}
