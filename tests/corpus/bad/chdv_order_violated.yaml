# expect: 7:25 lane_changes[0].chdvs.FHDV1.position
# FHDV2 must be behind FHDV1.
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV2: {position: -12 m}
      FHDV1: {position: -30 m}
