# expect: 7:9 timing.step
# The step is a duration; kilograms are a mass.
name: wrong_unit_duration
road:
  lanes: 3
timing:
  step: 0.2 kg
  prediction_horizon: 5
lane_changes:
  - target_lane: 1
