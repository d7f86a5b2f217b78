# Demo tour for the lab robot (config/lab_frame.yaml: workspace x -1.2..1.2 m, y -0.8..0.8 m,
# z 0.6..1.9 m). Starts and ends at rest at the centre; orientations stay within 15 degrees,
# where the lab frame keeps every cable taut. Format: docs/trajectory_node.md.
frame_id: world
waypoints:
  - time: 0.0
    position: [0.0, 0.0, 1.2]
    orientation: {x: 0.0, y: 0.0, z: 0.0, w: 1.0}
  - time: 3.0
    position: [0.6, 0.3, 1.4]
    orientation: {roll: 0.0, pitch: 0.0, yaw: 15.0}
  - time: 6.0
    position: [0.6, -0.4, 1.0]
    orientation: {roll: 10.0, pitch: -5.0, yaw: 0.0}
  - time: 9.0
    position: [-0.6, -0.4, 1.5]
    orientation: {roll: 0.0, pitch: 10.0, yaw: -15.0}
  - time: 12.0
    position: [-0.6, 0.4, 1.0]
    orientation: {roll: -10.0, pitch: 0.0, yaw: 5.0}
  - time: 15.0
    position: [0.0, 0.0, 1.2]
    orientation: {x: 0.0, y: 0.0, z: 0.0, w: 1.0}
