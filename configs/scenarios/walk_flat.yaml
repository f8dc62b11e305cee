# One A1 trots 10 m straight ahead at 0.5 m/s on flat ground (issue: locomotion).
name: walk_flat
seed: 0
duration_s: 22.0
terrain: {type: flat}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], goal: [10.0, 0.0], velocity_reference: [0.5, 0.0]}
controller: srb_nmpc
