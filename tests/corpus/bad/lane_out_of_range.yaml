# expect: 6:18 lane_changes[0].target_lane
road:
  lanes: 3
cav: {lane: 2}
lane_changes:
  - target_lane: 3
