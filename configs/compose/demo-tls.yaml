# The demo under Zenoh access control with mutual TLS: the sim-host is the team's router and
# holds a deny-by-default ACL (agent i publishes only robot/<i>/lowcmd, agent/<i>/** and its
# token; the sim-host alone lowstate, odom, world); the agents and the launcher connect as
# clients, each with its own certificate. `quadflock up` makes a throw-away CA, the
# certificates and each service's Zenoh config in <run>/zenoh/ (never committed). Port 0: the
# launcher picks a free loopback port at launch, so parallel runs never clash; name a port
# (tls/127.0.0.1:7462) for a fixed one. identity: usrpwd (tcp/ endpoints) | tls | both | none.
name: demo-tls
team: demo-tls
scenario: ../scenarios/stand.yaml
mode: lockstep
lockstep_timeout_ms: 200
security: {identity: tls}
services:
  simhost:
    role: simhost
    zenoh: {listen: ["tls/127.0.0.1:0"], multicast: false}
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
