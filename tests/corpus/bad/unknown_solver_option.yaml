# expect: 6:5 solver.options.primal_tol
# primal_tol is a daqp option, not an osqp one.
solver:
  backend: osqp
  options:
    primal_tol: 1.0e-6
    max_iter: 4000
lane_changes:
  - target_lane: 1
