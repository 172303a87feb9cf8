# yaml-language-server: $schema=../schemas/scenario.schema.json
# The paper's Figure 10: 50% active CHDVs in the "near" location (FHDV1,
# PHDV1) against the "far" location (FHDV2, PHDV2), bi-lane total time.
name: fig10_location
description: Near against far location of the active CHDVs (Figure 10).
timing:
  max_wait: 6 s
  max_time: 40 s
lane_changes:
  - target_lane: 1
  - target_lane: 2
sweep:
  samples: 30
  seed: 2023
  grid:
    traffic.speed_mean: {from: 45 mph, to: 80 mph, step: 5 mph}
    traffic.speed_std: {from: 1 mph, to: 8 mph, step: 1 mph}
  variants:
    - name: near
      set:
        lane_changes.*.chdvs.?HDV1.cooperation: active
        lane_changes.*.chdvs.?HDV2.cooperation: inactive
    - name: far
      set:
        lane_changes.*.chdvs.?HDV1.cooperation: inactive
        lane_changes.*.chdvs.?HDV2.cooperation: active
  report: [completed, failed, total_time, waiting_time]
