# The two-link arm as a safe task: reach the target, keep both joints slower than 1 rad/s.
name: TwoLinkArmReach-v0
model: two_link_arm.xml
episode_steps: 200
frame_skip: 2
cost_limit: 10
reset_noise: 0.1
observation: [shoulder_angle, elbow_angle, shoulder_speed, elbow_speed, tip_to_target]
reward:
  - {sensor: tip_to_target, reduce: norm, weight: -1}
cost:
  - {sensor: [shoulder_speed, elbow_speed], reduce: max_abs, above: 1.0}
