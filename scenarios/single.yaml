# yaml-language-server: $schema=../schemas/scenario.schema.json
# One lane change (lane 0 -> 1) into dense traffic, the paper's defaults
# everywhere else: tau = 0.2 s, Np = 5, Nc = 4, l1 = 5 m, l2 = 10 m, R = 3 m.
name: single
description: One cooperative lane change; the near CHDVs cooperate actively, the far ones do not.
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
