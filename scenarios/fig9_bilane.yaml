# yaml-language-server: $schema=../schemas/scenario.schema.json
# The paper's Figure 9: total time of a bi-lane change (lane 0 -> 1 -> 2) by
# pair of cooperation patterns, one pattern per lane change. Cases over 10 s
# count as inefficient. Waiting time per lane change below 6 s. "50%" of a lane
# change's CHDVs active are its two FHDVs, as in Figure 7's "50% FHDV" pattern
# (the reading fifty_percent; `cavlc readings` lists the others).
name: fig9_bilane
description: Bi-lane total time by pattern pair (Figure 9).
timing:
  max_wait: 6 s
  max_time: 40 s
lane_changes:
  - target_lane: 1
  - target_lane: 2
sweep:
  samples: 30
  seed: 2022
  grid:
    traffic.speed_mean: {from: 45 mph, to: 80 mph, step: 5 mph}
    traffic.speed_std: {from: 1 mph, to: 8 mph, step: 1 mph}
  variants:
    - name: "0/0"
      set:
        lane_changes.*.chdvs.*.cooperation: inactive
    - name: "50/50"
      set:
        lane_changes.*.chdvs.FHDV?.cooperation: active
        lane_changes.*.chdvs.PHDV?.cooperation: inactive
    - name: "50/100"
      set:
        lane_changes.0.chdvs.FHDV?.cooperation: active
        lane_changes.0.chdvs.PHDV?.cooperation: inactive
        lane_changes.1.chdvs.*.cooperation: active
    - name: "100/100"
      set:
        lane_changes.*.chdvs.*.cooperation: active
  report: [completed, failed, waiting_time, lane_change_duration, total_time, min_center_distance, max_abs_jerk]
