# yaml-language-server: $schema=../schemas/scenario.schema.json
# The paper's Figure 7: feasibility of starting the lane change by
# cooperation pattern, over a (mean, standard deviation) grid of initial
# speeds. The paper does not give its grid; this one is documented in
# docs/scenarios.md. Waiting limit 4 s: the paper's "20 time steps" of 0.2 s
# (its text also says "2 seconds"; docs/model.md explains the reading).
name: fig7_feasibility
description: Feasibility of a single lane change by cooperation pattern (Figure 7).
timing:
  max_wait: 4 s
  max_time: 20 s
lane_changes:
  - target_lane: 1
sweep:
  samples: 30
  seed: 2021
  grid:
    traffic.speed_mean: {from: 45 mph, to: 80 mph, step: 5 mph}
    traffic.speed_std: {from: 1 mph, to: 8 mph, step: 1 mph}
  variants:
    - name: "0%"
      set:
        lane_changes.*.chdvs.*.cooperation: inactive
    - name: "50% FHDV"
      set:
        lane_changes.*.chdvs.FHDV?.cooperation: active
        lane_changes.*.chdvs.PHDV?.cooperation: inactive
    - name: "50% PHDV"
      set:
        lane_changes.*.chdvs.FHDV?.cooperation: inactive
        lane_changes.*.chdvs.PHDV?.cooperation: active
    - name: "100%"
      set:
        lane_changes.*.chdvs.*.cooperation: active
  report: [feasible_first_try, feasible_within_wait, waiting_time, solver_failures]
