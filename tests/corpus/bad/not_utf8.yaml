# expect: 3:17 -
name: not_utf8
description: cafÿ latte
lane_changes: [{target_lane: 1}]
