# quadflock up configs/compose/consensus_off.yaml: the consensus_off scenario with one OS process per
# agent over Zenoh, after the one-shot planner (its plan file goes to every agent).
name: consensus_off
team: consensus-off
scenario: ../scenarios/consensus_off.yaml
mode: lockstep
lockstep_timeout_ms: 500
services:
  planner:
    role: planner
  simhost:
    role: simhost
  agent1:
    role: agent
    id: 1
    depends_on: [simhost, planner]
  agent2:
    role: agent
    id: 2
    depends_on: [simhost, planner]
