# expect: 7:15 lane_changes[0].chdvs.FHDV1.cooperaton
# hint: did you mean 'cooperation'?
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV2: {cooperation: inactive}
      FHDV1: {cooperaton: active}
      PHDV1: {cooperation: active}
