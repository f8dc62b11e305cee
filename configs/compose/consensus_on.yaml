# quadflock up configs/compose/consensus_on.yaml: the consensus_on scenario with one OS process per
# agent over Zenoh, after the one-shot planner (its plan file goes to every agent).
name: consensus_on
team: consensus-on
scenario: ../scenarios/consensus_on.yaml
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
