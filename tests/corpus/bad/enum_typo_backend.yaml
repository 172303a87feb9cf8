# expect: 4:12 solver.backend
# hint: did you mean 'piqp'?
solver:
  backend: piqpp
lane_changes:
  - target_lane: 1
