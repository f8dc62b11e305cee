# quadflock up configs/compose/demo-stand.yaml: the sim-host and two joint-PD agents standing, each its own OS process, over Zenoh (peer
# mode, multicast scouting on loopback). Paths are relative to this file.
name: demo-stand
team: demo-stand
scenario: ../scenarios/stand.yaml
mode: lockstep
lockstep_timeout_ms: 200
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
