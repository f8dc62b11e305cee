# quadflock up's demo: the paper's intersecting-references experiment (V-B, cf. intersect.yaml)
# with one obstacle past the crossing. Two A1s under the HOCBF-DNMPC on crossing velocity
# references over 5 cm blocks bend apart where the references meet (robot-robot HOCBF),
# then pass either side of the obstacle (robot-obstacle HOCBF) and reach their goals (~13 s).
name: demo
seed: 0
duration_s: 16.0
terrain: {type: blocks, max_height_m: 0.05, seed: 11, block_size_m: 0.4}
obstacles:
  - {x: 3.7, y: 1.5, radius: 0.15}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], goal: [5.0, 3.0], velocity_reference: [0.4, 0.24]}
  - {id: 2, start: [0.0, 3.0, 0.0], goal: [5.0, 0.0], velocity_reference: [0.4, -0.24]}
controller: hocbf_dnmpc
# as intersect.yaml: the goals end 3 m apart, so no consensus term pulls the pair together
robot_overrides:
  consensus: {w: 0.0}
  deviations: {consensus.w: "demo: crossing references whose goals end 3 m apart; consensus off"}
