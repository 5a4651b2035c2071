# formation-bridge configuration: every value in SI units (m, s, rad, m/s, 1/s).
# Run:  formation-bridge --config this.yaml [--port ID=DEVICE ...] [--speed-scale 0.3]
# Add a `simulation:` section (see docs/configuration.md) to make it a scenario for --mock.

control_period: 0.02          # s, T_e: one control step per robot every period
duration: 60.0                # s, run length (--duration overrides)

arena:                        # m, the floor area robots must stay in
  x_min: 0.0
  x_max: 3.2
  y_min: 0.0
  y_max: 2.0

robots:                       # one entry per robot; priority 1 is the highest
  - id: "1"
    port: /dev/ttyUSB0        # serial device or URL: /dev/rfcomm0, socket://host:port
    priority: 1
    marker: 1                 # fiducial marker id on its top plate (tracker)
    initial_pose: [0.5, 1.3, 0.0]   # x m, y m, theta rad: start of odometry
  - id: "2"
    port: /dev/rfcomm0
    priority: 2
    marker: 2
    initial_pose: [0.5, 0.7, 0.0]
  - id: "3"
    port: socket://192.0.2.10:4001
    priority: 3
    marker: 3
    start_time: 0.0           # s, when its agent joins the formation
    initial_pose: [0.2, 1.0, 0.0]

obstacles:                    # circles, m
  - {x: 1.5, y: 0.6, radius: 0.05}

formation:
  assignment: greedy          # greedy (the paper's Algorithm 1) or optimal (Hungarian, on events)
  nodes:                      # distance D_j m, angle Phi_j rad from the main target's heading
    - {distance: 0.3, angle: 0.0}
    - {distance: 0.3, angle: 1.5707963}
    - {distance: 0.3, angle: -1.5707963}
    # - {distance: 0.3, angle: 3.1415927, active_from: 40.0}   # a node added while running (s)

trajectory:                   # the main target
  type: line                  # line | circle | polyline
  start: [0.8, 1.0]           # m
  heading: 0.0                # rad
  speed: 0.042                # m/s, v_T
  # circle:   center: [1.6, 1.0], radius: 0.6, start_angle: -1.5707963, clockwise: false
  # polyline: waypoints: [[0.5, 1.0], [2.5, 1.0], [2.5, 1.5]]
  # pauses: [[10.0, 15.0]]    # s, windows in which the target stands still
  stop_time: 40.0             # s, the target stops for good (here 1.7 m on, the nodes still inside the arena)

controller:                   # the paper's gains (docs/controller.md §7.2)
  v_max: 0.15                 # m/s
  sigma: 0.10                 # m
  k1: 3.0                     # 1/s
  mu: 3.0                     # pull of the normalised limit cycle
  robot_radius: 0.065         # m, R_r
  delta: 0.04                 # m, safety margin in R_I = R_O + R_r + delta
  xi_rate: 0.025              # m/s, growth of R_c in the repulsive phase
  epsilon_d: 0.01             # m, on-node zone (left at twice this)
  hysteresis: 0.04            # m, assignment hysteresis
  exit_margin: 0.01           # m, avoidance ends beyond R_I + exit_margin
  perception_range: 1.0       # m
  avoid_robots: true          # other robots are moving obstacles (false: paper-faithful)

robot_geometry:               # m; measure your robots, the axle track is not confirmed by K-Team
  wheel_radius: 0.021
  axle_track: 0.0885
  body_radius: 0.065

pose_source: odometry         # odometry (encoders from initial_pose), camera (the tracker); sim in --mock

# camera:                     # needed for pose_source: camera
#   calibration: calib.yaml   # from 'tracker-calibrate floor'
#   source: 0                 # device index, video file or stream URL
#   latency: 0.03             # s, capture to receipt
#   rate: 25                  # Hz
#   dictionary: DICT_4X4_50
#   marker_size: 0.07         # m, black square
#   robot_marker_height: 0.07 # m above the floor
#   obstacle_marker_height: 0.10

safety:                       # the supervisor's limits
  max_pose_age: 0.2           # s, from frame capture time
  min_gap: 0.005              # m between bodies
  min_battery: 6.8            # V
  blocked_ratio: 0.3          # measured / set-point under which a wheel counts as blocked
  blocked_time: 1.0           # s
  max_link_lag: 0.1           # s

watch:                        # when a robot is reported stuck (the run FAILS) or oscillating (an event)
  stuck_time: 10.0            # s off its node without getting min_progress closer to it
  min_progress: 0.01          # m
  oscillation_switches: 20    # changes of mode or of the body avoided ...
  oscillation_time: 10.0      # s ... within this window
  hold_time: 30.0             # s waiting in avoid-hold (node inside an obstacle) before it counts as stuck

recording:                    # what run.mcap and the live view (--live) carry
  camera_rate: 5.0            # Hz, camera images recorded (0: none); only with a camera
  scene_rate: 10.0            # Hz, arena scenes (/arena) recorded; poses and control rows every step
