# expect: 5:18 lane_changes[0].target_lane
road:
  lanes: 3
lane_changes:
  - target_lane: 2
