# expect: 4:1 -
lane_changes:
  - target_lane: 1
	chdvs: {}
