# expect: 8:25 lane_changes[0].chdvs.PHDV2.position
# 4 m apart, but two buffer circles of radius 3 m need more than 6 m.
vehicle: {buffer_radius: 3 m}
lane_changes:
  - target_lane: 1
    chdvs:
      PHDV1: {position: 12 m, cooperation: active}
      PHDV2: {position: 16 m}
