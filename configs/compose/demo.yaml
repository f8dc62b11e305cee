# quadflock up (no argument): the sim-host and two HOCBF-DNMPC agents, each its own OS process,
# over Zenoh (peer mode, multicast scouting on loopback), crossing on 5 cm blocks past an
# obstacle (scenarios/demo.yaml). The joint-PD stand is demo-stand.yaml. Paths are relative to this file.
name: demo
team: demo
scenario: ../scenarios/demo.yaml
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
