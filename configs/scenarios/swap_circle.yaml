# Issue 19's stress case: three robots swap to the opposite points of a circle of radius 2.5 m
# through five obstacles (one at the centre, four on a 1.6 m ring) on flat ground; every path
# crosses the centre, so the team meets there with obstacles on both sides (the min-form
# HOCBF's kink: docs/notes/lateral.md).
name: swap_circle
seed: 0
duration_s: 40.0
terrain: {type: flat}
obstacles:
  - {x: 0.0, y: 0.0, radius: 0.12, height: 0.6}
  - {x: 1.131, y: 1.131, radius: 0.12, height: 0.6}
  - {x: -1.131, y: 1.131, radius: 0.12, height: 0.6}
  - {x: -1.131, y: -1.131, radius: 0.12, height: 0.6}
  - {x: 1.131, y: -1.131, radius: 0.12, height: 0.6}
agents:
  - {id: 1, start: [0.0, 2.5, -1.5708], goal: [0.0, -2.5]}
  - {id: 2, start: [-2.165, -1.25, 0.5236], goal: [2.165, 1.25]}
  - {id: 3, start: [2.165, -1.25, 2.618], goal: [-2.165, 1.25]}
controller: hocbf_dnmpc
