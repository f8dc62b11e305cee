# quadflock up configs/compose/four_agents.yaml: the four_agents scenario with one OS process per
# agent over Zenoh, after the one-shot planner (its plan file goes to every agent).
name: four_agents
team: four-agents
scenario: ../scenarios/four_agents.yaml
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
  agent3:
    role: agent
    id: 3
    depends_on: [simhost, planner]
  agent4:
    role: agent
    id: 4
    depends_on: [simhost, planner]
