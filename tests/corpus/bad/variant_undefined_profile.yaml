# expect: 8:45 sweep.variants[0].set.lane_changes.*.chdvs.*.cooperation
lane_changes:
  - target_lane: 1
sweep:
  variants:
    - name: all_polite
      set:
        lane_changes.*.chdvs.*.cooperation: polite
