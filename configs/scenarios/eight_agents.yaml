# Issue 20's eight robots: the `field` family's world of seed 0 (ops/worlds.py field_scenario, its
# coordinates rounded to the millimetre): two teams of four cross on a 16 x 16 m field of 5 cm blocks,
# 1 through 4 west -> east, 5 through 8 south -> north, through 20 obstacles; both teams reach the
# centre together, so the references alone collide there. `quadflock eval --family field --agents 8`
# draws such worlds.
name: eight_agents
seed: 0
duration_s: 46.4
terrain: {type: blocks, max_height_m: 0.05, seed: 0, block_size_m: 0.4, size_m: [16.0, 16.0], area_m: [-8.0, -8.0, 8.0, 8.0]}
obstacles:
  - {x: 0.864, y: 3.141, radius: 0.12}
  - {x: -2.539, y: -2.061, radius: 0.12}
  - {x: 2.928, y: -0.03, radius: 0.12}
  - {x: 1.859, y: -3.349, radius: 0.12}
  - {x: 2.025, y: -2.728, radius: 0.12}
  - {x: -0.506, y: -3.049, radius: 0.12}
  - {x: -3.494, y: 0.917, radius: 0.12}
  - {x: 0.648, y: -1.729, radius: 0.12}
  - {x: 2.578, y: 2.994, radius: 0.12}
  - {x: 2.478, y: 2.017, radius: 0.12}
  - {x: -0.432, y: 2.036, radius: 0.12}
  - {x: 0.547, y: -1.241, radius: 0.12}
  - {x: -0.173, y: -2.973, radius: 0.12}
  - {x: -1.884, y: -0.83, radius: 0.12}
  - {x: -1.751, y: 0.399, radius: 0.12}
  - {x: -2.216, y: -2.686, radius: 0.12}
  - {x: 2.783, y: -2.751, radius: 0.12}
  - {x: -0.129, y: 0.638, radius: 0.12}
  - {x: -3.171, y: 2.537, radius: 0.12}
  - {x: 0.879, y: 0.308, radius: 0.12}
agents:
  - {id: 1, start: [-5.0, 2.146, 0.0], goal: [5.0, 2.146]}
  - {id: 2, start: [-5.0, 1.146, 0.0], goal: [5.0, 1.146]}
  - {id: 3, start: [-5.0, 0.146, 0.0], goal: [5.0, 0.146]}
  - {id: 4, start: [-5.0, -0.854, 0.0], goal: [5.0, -0.854]}
  - {id: 5, start: [-1.068, -5.0, 1.571], goal: [1.932, 5.0]}
  - {id: 6, start: [-0.068, -5.0, 1.571], goal: [-1.068, 5.0]}
  - {id: 7, start: [0.932, -5.0, 1.571], goal: [-0.068, 5.0]}
  - {id: 8, start: [1.932, -5.0, 1.571], goal: [0.932, 5.0]}
controller: hocbf_dnmpc
