# expect: 3:15 lane_changes
name: nothing_to_do
lane_changes: []
