# expect: 9:13 sweep.variants[1].name
lane_changes:
  - target_lane: 1
sweep:
  variants:
    - name: near
      set:
        lane_changes.*.chdvs.?HDV1.cooperation: active
    - name: near
      set:
        lane_changes.*.chdvs.?HDV2.cooperation: active
