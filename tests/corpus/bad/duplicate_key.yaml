# expect: 6:1 timing
# PyYAML would silently keep the second timing.
timing:
  step: 0.2 s
lane_changes: [{target_lane: 1}]
timing:
  step: 0.1 s
