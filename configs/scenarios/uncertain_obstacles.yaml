# Paper V-B: two robots, nine obstacles whose perceived positions are off by up to 10 cm,
# over wooden blocks; references from the A* + potential-field planner.
name: uncertain_obstacles
seed: 0
duration_s: 30.0
terrain: {type: blocks, max_height_m: 0.05, seed: 5, block_size_m: 0.4}
random_obstacles: {count: 9, region: [1.5, -2.0, 6.5, 2.0], radius: 0.15, seed: 9}
obstacle_uncertainty_m: 0.1
agents:
  - {id: 1, start: [0.0, 0.5, 0.0], goal: [8.0, 0.5]}
  - {id: 2, start: [0.0, -0.5, 0.0], goal: [8.0, -0.5]}
controller: hocbf_dnmpc
