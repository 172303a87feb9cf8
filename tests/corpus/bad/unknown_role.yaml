# expect: 6:7 lane_changes[0].chdvs.FHDV3
# There are only FHDV2, FHDV1, PHDV1, PHDV2.
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV3: {cooperation: active}
      PHDV1: {cooperation: active}
