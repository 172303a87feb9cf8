# expect: 6:25 lane_changes[0].chdvs.FHDV1.position
# A following CHDV starts behind the TCAV.
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV1: {position: 8 m, cooperation: active}
