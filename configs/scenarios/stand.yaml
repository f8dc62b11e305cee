# Two A1s stand up side by side and hold their height: the foundation's demo.
name: stand
seed: 0
duration_s: 4.0
robot: a1
terrain: {type: flat}
obstacles:
  - {x: 2.0, y: 0.0, radius: 0.15}
obstacle_uncertainty_m: 0.0
agents:
  - {id: 1, start: [0.0, 0.5, 0.0], velocity_reference: [0.0, 0.0]}
  - {id: 2, start: [0.0, -0.5, 0.0], velocity_reference: [0.0, 0.0]}
controller: stand
