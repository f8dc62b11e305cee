# quadflock up configs/compose/push_pair.yaml: the push_pair scenario with one OS process per
# agent over Zenoh.
name: push_pair
team: push-pair
scenario: ../scenarios/push_pair.yaml
mode: lockstep
lockstep_timeout_ms: 500
services:
  simhost:
    role: simhost
  agent1:
    role: agent
    id: 1
    depends_on:
      simhost: {condition: service_healthy}  # its liveliness token is up
  agent2:
    role: agent
    id: 2
    depends_on:
      simhost: {condition: service_healthy}  # its liveliness token is up
