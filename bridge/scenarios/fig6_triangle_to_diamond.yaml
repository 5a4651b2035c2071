# Paper Fig. 6: three robots placed at random join a moving triangle; at t = 40 s a fourth
# robot is added and the structure becomes a diamond (the triangle plus one node behind).
# The structure moves at v_T = 4.2 cm/s for 70 s (2.94 m). A straight line of that length with
# 0.3 m nodes does not fit in the 3.2 m x 2.0 m arena, so the main target runs on a circle of
# 0.6 m around the arena's centre; the whole run stays inside the arena.
control_period: 0.02
duration: 70.0
arena: {x_min: 0.0, x_max: 3.2, y_min: 0.0, y_max: 2.0}
robots:
  - {id: "1", priority: 1, marker: 1}
  - {id: "2", priority: 2, marker: 2}
  - {id: "3", priority: 3, marker: 3}
  - {id: "4", priority: 4, marker: 4, start_time: 40.0}
obstacles: []
formation:
  assignment: greedy
  nodes:
    - {distance: 0.3, angle: 0.0}
    - {distance: 0.3, angle: 1.5707963}
    - {distance: 0.3, angle: -1.5707963}
    - {distance: 0.3, angle: 3.1415927, active_from: 40.0}
trajectory: {type: circle, center: [1.6, 1.0], radius: 0.6, start_angle: -1.5707963, speed: 0.042}
controller: {v_max: 0.15, sigma: 0.10, k1: 3.0, mu: 3.0, robot_radius: 0.065, delta: 0.04}
pose_source: sim
simulation:
  seed: 6
  pose_noise: {position: 0.002, heading: 0.0087}
  random_initial_poses: {region: [0.9, 2.3, 0.15, 0.9], min_separation: 0.35}   # x_min x_max y_min y_max
  initial_poses:
    "4": [0.25, 1.75, 0.0]    # waits in a corner, away from the structure's path, until it joins
