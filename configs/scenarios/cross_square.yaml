# Issue 19's stress case: four robots start at the corners of a 3.6 m square and walk to the
# opposite corners on flat ground, so all four references cross the centre at about the same
# time (the references alone collide there); no obstacles: the team has only itself to avoid.
name: cross_square
seed: 0
duration_s: 35.0
terrain: {type: flat}
agents:
  - {id: 1, start: [-1.8, -1.8, 0.7854], goal: [1.8, 1.8]}
  - {id: 2, start: [1.8, -1.8, 2.3562], goal: [-1.8, 1.8]}
  - {id: 3, start: [1.8, 1.8, -2.3562], goal: [-1.8, -1.8]}
  - {id: 4, start: [-1.8, 1.8, -0.7854], goal: [1.8, -1.8]}
controller: hocbf_dnmpc
