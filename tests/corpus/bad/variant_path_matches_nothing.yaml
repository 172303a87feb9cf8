# expect: 9:9 sweep.variants[0].set.lane_changes.1.chdvs.*.cooperation
# There is a single lane change: lane_changes.1 matches nothing.
lane_changes:
  - target_lane: 1
sweep:
  variants:
    - name: second_active
      set:
        lane_changes.1.chdvs.*.cooperation: active
