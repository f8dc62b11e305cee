# A lateral push on the trunk mid-walk; the robot must keep walking to the goal.
name: push
seed: 0
duration_s: 14.0
terrain: {type: flat}
agents:
  - {id: 1, start: [0.0, 0.0, 0.0], goal: [5.0, 0.0], velocity_reference: [0.5, 0.0]}
disturbances:
  - {agent: 1, t: 5.0, force: [0.0, 60.0, 0.0], duration_s: 0.2}
controller: srb_nmpc
