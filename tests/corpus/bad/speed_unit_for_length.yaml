# expect: 5:15 road.lane_width
# A speed unit given to a length.
road:
  lanes: 3
  lane_width: 65 mph
lane_changes:
  - target_lane: 1
