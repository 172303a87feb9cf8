# yaml-language-server: $schema=../schemas/scenario.schema.json
# Three lane changes in a row on a four-lane road: lane 0 -> 1 -> 2 -> 3, each
# target lane with its own four CHDVs, the near ones active, the far ones a mix.
name: four_lane
description: Three lane changes (0 -> 1 -> 2 -> 3) on a four-lane road; near CHDVs active, far ones mixed.
road:
  lanes: 4
  lane_width: 3.7 m
timing:
  step: 0.2 s
  prediction_horizon: 5
  control_horizon: 4
  max_wait: 6 s
  max_time: 60 s
traffic:
  speed_mean: 65 mph
  speed_std: 3 mph
  seed: 7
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
      PHDV2: {cooperation: inactive}
  - target_lane: 3
    chdvs:
      FHDV2: {cooperation: inactive}
      FHDV1: {cooperation: active}
      PHDV1: {cooperation: active}
      PHDV2: {cooperation: active}
