# expect: 6:11 vehicle.length
# A quoted number without its unit: write 4.0 or "4.0 m".
lane_changes:
  - target_lane: 1
vehicle:
  length: "4.0"
  width: 1.8 m
