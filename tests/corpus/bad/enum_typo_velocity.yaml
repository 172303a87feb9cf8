# expect: 5:15 cooperation.polite.velocity
# hint: did you mean 'hard'?
cooperation:
  polite:
    velocity: hrd
    a_max: 2 m/s^2
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV1: {cooperation: polite}
