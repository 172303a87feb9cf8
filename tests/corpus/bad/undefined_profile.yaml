# expect: 9:28 lane_changes[0].chdvs.PHDV1.cooperation
cooperation:
  polite:
    velocity: soft
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV1: {cooperation: polite}
      PHDV1: {cooperation: politer}
