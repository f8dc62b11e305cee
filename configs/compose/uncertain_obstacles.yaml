# quadflock up configs/compose/uncertain_obstacles.yaml: the uncertain_obstacles scenario with one OS process per
# agent over Zenoh, after the one-shot planner (its plan file goes to every agent;
# the agents start once it has completed and the sim-host is healthy).
name: uncertain_obstacles
team: uncertain-obstacles
scenario: ../scenarios/uncertain_obstacles.yaml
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
