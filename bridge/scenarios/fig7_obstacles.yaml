# Paper Fig. 7: three robots join a moving triangle; two obstacles block two of them.
# Arena 3.2 m x 2.0 m; the structure starts at (1.0, 1.0) heading +x at v_T = 4.2 cm/s.
control_period: 0.02          # s
duration: 30.0                # s
arena: {x_min: 0.0, x_max: 3.2, y_min: 0.0, y_max: 2.0}   # m
robots:
  - {id: "1", priority: 1, marker: 1}
  - {id: "2", priority: 2, marker: 2}
  - {id: "3", priority: 3, marker: 3}
obstacles:                    # m
  - {x: 1.05, y: 0.55, radius: 0.05, marker: 20}
  - {x: 0.65, y: 1.02, radius: 0.05, marker: 21}
formation:
  assignment: greedy
  nodes:                      # distance m, angle rad from the main target's heading
    - {distance: 0.3, angle: 0.0}
    - {distance: 0.3, angle: 1.5707963}
    - {distance: 0.3, angle: -1.5707963}
trajectory: {type: line, start: [1.0, 1.0], heading: 0.0, speed: 0.042}
controller: {v_max: 0.15, sigma: 0.10, k1: 3.0, mu: 3.0, robot_radius: 0.065, delta: 0.04}
pose_source: sim
simulation:
  seed: 7
  pose_noise: {position: 0.002, heading: 0.0087}   # at most 2 mm and 0.5 deg, like a ceiling camera
  initial_poses:              # x m, y m, theta rad
    "1": [0.4, 1.5, 0.0]
    "2": [0.1, 0.6, 0.0]
    "3": [0.7, 0.2, 1.0]
