# The same on random wooden-block terrain up to 5 cm (the paper's rough-terrain experiment).
name: walk_rough
seed: 0
duration_s: 22.0
terrain: {type: blocks, max_height_m: 0.05, seed: 3, block_size_m: 0.4}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], goal: [10.0, 0.0], velocity_reference: [0.5, 0.0]}
controller: srb_nmpc
