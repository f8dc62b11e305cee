# Trot on the spot while turning at 0.5 rad/s.
name: turn
seed: 0
duration_s: 8.0
terrain: {type: flat}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], velocity_reference: [0.0, 0.0], yaw_rate_reference: 0.5}
controller: srb_nmpc
