# Issue 19's stress case: two robots pass head-on in a corridor between two walls of obstacles,
# their lanes 0.55 m apart (the references alone come within d_th = 0.6 m of each other) and each
# lane 0.9 m from its wall's centres (0.78 m from the surface). Kept apart to d_th, each robot is
# pressed toward its wall to within ~0.7 m of it; the LJ well (0.95 m) asks for more room than
# the corridor has (2.11 m between the surfaces), so both barriers and the consensus term act
# at once on a robot moving sideways.
name: squeeze_wall
seed: 0
duration_s: 22.0
terrain: {type: flat}
obstacles:
  - {x: 1.50, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 1.80, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 2.10, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 2.40, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 2.70, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 3.00, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 3.30, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 3.60, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 3.90, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 4.20, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 4.50, y: -0.90, radius: 0.12, height: 0.6}
  - {x: 1.50, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 1.80, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 2.10, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 2.40, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 2.70, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 3.00, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 3.30, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 3.60, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 3.90, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 4.20, y: 1.45, radius: 0.12, height: 0.6}
  - {x: 4.50, y: 1.45, radius: 0.12, height: 0.6}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], goal: [6.0, 0.0]}
  - {id: 2, start: [6.0, 0.55, 3.1416], goal: [0.0, 0.55]}
controller: hocbf_dnmpc
