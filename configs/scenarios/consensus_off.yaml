# Paper V-B "Consensus protocol" (Fig. 6): two robots, nine uncertain obstacles, blocks,
# consensus off. Compare the inter-agent distance once clear of the obstacles.
name: consensus_off
seed: 0
duration_s: 34.0
terrain: {type: blocks, max_height_m: 0.05, seed: 5, block_size_m: 0.4}
random_obstacles: {count: 9, region: [1.5, -2.0, 5.0, 2.0], radius: 0.15, seed: 9}
obstacle_uncertainty_m: 0.1
agents:
  - {id: 1, start: [0.0, 0.7, 0.0], goal: [10.0, 0.7]}
  - {id: 2, start: [0.0, -0.7, 0.0], goal: [10.0, -0.7]}
controller: hocbf_dnmpc
robot_overrides:
  consensus: {w: 0.0}
  deviations: {consensus.w: "w = 0: the paper's own no-consensus comparison (Sec. V-B, Fig. 6)"}
