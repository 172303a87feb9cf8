# yaml-language-server: $schema=../schemas/scenario.schema.json
# The paper's bi-lane change (its Figure 8): lane 0 -> 1 -> 2, each target
# lane with its own four CHDVs. Waiting time below 6 s, as for its Figure 9.
name: bilane
description: Bi-lane change, 50% active CHDVs on the first target lane and 100% on the second.
road:
  lanes: 3
  lane_width: 3.7 m
timing:
  step: 0.2 s
  prediction_horizon: 5
  control_horizon: 4
  max_wait: 6 s
  max_time: 40 s
traffic:
  speed_mean: 65 mph
  speed_std: 3 mph
  seed: 11
lane_changes:
  - target_lane: 1
    chdvs:
      FHDV2: {cooperation: inactive}
      FHDV1: {cooperation: active}
      PHDV1: {cooperation: active}
      PHDV2: {cooperation: inactive}
  - target_lane: 2
    chdvs:
      FHDV2: {cooperation: active}
      FHDV1: {cooperation: active}
      PHDV1: {cooperation: active}
      PHDV2: {cooperation: active}
