# expect: 7:19 lane_changes[0].chdvs.PHDV1.id
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV2: {id: car7}
      FHDV1: {id: car8, cooperation: active}
      PHDV1: {id: car7, cooperation: active}
