# expect: 2:1 -
- target_lane: 1
- target_lane: 2
