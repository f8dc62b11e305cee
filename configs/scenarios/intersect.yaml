# Paper V-B "Modifications of trajectories by DNMPC": two robots on crossing velocity
# references over 5 cm wooden blocks; the HOCBF-DNMPCs must bend them apart.
name: intersect
seed: 0
duration_s: 24.0
terrain: {type: blocks, max_height_m: 0.05, seed: 11, block_size_m: 0.4}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], goal: [5.0, 3.0], velocity_reference: [0.4, 0.24]}
  - {id: 2, start: [0.0, 3.0, 0.0], goal: [5.0, 0.0], velocity_reference: [0.4, -0.24]}
controller: hocbf_dnmpc
# The goals end 3 m apart: a consensus term pulling the pair to sigma's ~0.95 m equilibrium
# would fight them, so this experiment runs without it (as the paper's Fig. 6 separates the two).
robot_overrides:
  consensus: {w: 0.0}
  deviations: {consensus.w: "intersect: crossing references whose goals end 3 m apart; consensus off"}
