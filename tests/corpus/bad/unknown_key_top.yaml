# expect: 4:1 timming
# hint: did you mean 'timing'?
name: unknown_key_top
timming:
  step: 0.2 s
lane_changes:
  - target_lane: 1
