# expect: 1:1 -
# name: nothing here
# lane_changes:
#   - target_lane: 1
