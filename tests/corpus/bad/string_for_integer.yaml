# expect: 3:10 road.lanes
road:
  lanes: three
  lane_width: 3.7 m
lane_changes:
  - target_lane: 1
