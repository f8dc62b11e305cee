# Paper V-B: four robots through 20 random obstacles over wooden blocks.
name: four_agents
seed: 0
duration_s: 45.0  # the detours round the field end by 29 s nominal; the last two arrive after the first two
terrain: {type: blocks, max_height_m: 0.05, seed: 21, block_size_m: 0.4}
random_obstacles: {count: 20, region: [1.5, -3.0, 8.5, 3.0], radius: 0.12, seed: 13}
obstacle_uncertainty_m: 0.05
agents:
  - {id: 1, start: [0.0, 1.8, 0.0], goal: [10.0, 1.8]}
  - {id: 2, start: [0.0, 0.6, 0.0], goal: [10.0, 0.6]}
  - {id: 3, start: [0.0, -0.6, 0.0], goal: [10.0, -0.6]}
  - {id: 4, start: [0.0, -1.8, 0.0], goal: [10.0, -1.8]}
controller: hocbf_dnmpc
