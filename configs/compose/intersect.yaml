# quadflock up configs/compose/intersect.yaml: the intersect scenario with one OS process per
# agent over Zenoh.
name: intersect
team: intersect
scenario: ../scenarios/intersect.yaml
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
