# expect: 5:9 cav.lane
road:
  lanes: 2
cav:
  lane: 2
  speed: 30 m/s
lane_changes:
  - target_lane: 1
