# Paper V-B "Safety with disturbances": side-by-side straight references; robot 1 is pushed
# toward robot 2, which must move away and keep the distance.
name: push_pair
seed: 0
duration_s: 24.0
terrain: {type: flat}
agents:
  - {id: 1, start: [0.0, 0.55, 0.0], goal: [6.0, 0.55], velocity_reference: [0.4, 0.0]}
  - {id: 2, start: [0.0, -0.55, 0.0], goal: [6.0, -0.55], velocity_reference: [0.4, 0.0]}
disturbances:
  - {agent: 1, t: 5.0, force: [0.0, -70.0, 0.0], duration_s: 0.2}
controller: hocbf_dnmpc
