# expect: 3:1 -
# No lane_changes at all.
name: missing_lane_changes
road:
  lanes: 3
timing:
  step: 0.2 s
