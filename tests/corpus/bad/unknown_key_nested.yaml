# expect: 6:3 timing.stepp
# hint: did you mean 'step'?
lane_changes:
  - target_lane: 1
timing:
  stepp: 0.1 s
  max_wait: 2 s
