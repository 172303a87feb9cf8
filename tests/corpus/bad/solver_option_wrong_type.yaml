# expect: 5:15 solver.options.max_iter
solver:
  backend: piqp
  options:
    max_iter: "a lot"
lane_changes:
  - target_lane: 1
