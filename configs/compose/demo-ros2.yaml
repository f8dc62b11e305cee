# quadflock up configs/compose/demo-ros2.yaml: the demo, and its ROS 2 standard topics under
# rmw_zenoh's names (docs/notes/ros2.md): a ROS 2 node on rmw_zenoh (same domain, a router or
# peers it can reach) sees /<team>/tf, /<team>/robot_1/joint_states, ... and the graph's
# nodes quadflock_simhost and quadflock_agent_<i>.
name: demo-ros2
team: demo
scenario: ../scenarios/stand.yaml
mode: lockstep
lockstep_timeout_ms: 200
ros2:
  enabled: true
  # domain_id: 0          # default: $ROS_DOMAIN_ID, else 0
  # namespace: demo       # default: the team
services:
  simhost:
    role: simhost
  agent1:
    role: agent
    id: 1
    depends_on:
      simhost: {condition: service_healthy}
  agent2:
    role: agent
    id: 2
    depends_on:
      simhost: {condition: service_healthy}
