# The demo with explicit Zenoh endpoints and multicast scouting off: the shape of a
# multi-machine deployment (put the sim-host's address in place of 127.0.0.1).
name: demo-tcp
team: demo-tcp
scenario: ../scenarios/stand.yaml
mode: lockstep
lockstep_timeout_ms: 200
services:
  simhost:
    role: simhost
    zenoh: {listen: ["tcp/127.0.0.1:7461"], multicast: false}
  agent1:
    role: agent
    id: 1
    depends_on:
      simhost: {condition: service_healthy}  # its liveliness token is up
    zenoh: {connect: ["tcp/127.0.0.1:7461"], multicast: false}
  agent2:
    role: agent
    id: 2
    depends_on:
      simhost: {condition: service_healthy}  # its liveliness token is up
    zenoh: {connect: ["tcp/127.0.0.1:7461"], multicast: false}
