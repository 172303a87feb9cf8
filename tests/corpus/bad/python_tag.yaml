# expect: 3:14 description
name: python_tag
description: !!python/object/apply:os.system ["echo pwned"]
lane_changes: [{target_lane: 1}]
