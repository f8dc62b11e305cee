# quadflock up configs/compose/consensus_off.yaml: the consensus_off scenario with one OS process per
# agent over Zenoh, after the one-shot planner (its plan file goes to every agent;
# the agents start once it has completed and the sim-host is healthy).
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
    depends_on:
      simhost: {condition: service_healthy}  # its liveliness token is up
      planner: {condition: service_completed_successfully}  # the plan file is written
  agent2:
    role: agent
    id: 2
    depends_on:
      simhost: {condition: service_healthy}  # its liveliness token is up
      planner: {condition: service_completed_successfully}  # the plan file is written
