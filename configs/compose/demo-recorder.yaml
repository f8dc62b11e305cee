# The demo with the MCAP recorder as its own service (issue 7, "a dead recorder"): the sim-host
# does not record in-process; the recorder writes log.mcap, and after each restart a new
# log.N.mcap (never overwriting); summary.json's recorder_gaps says when it was down.
# Try: quadflock chaos ../scenarios/stand.yaml --kill recorder@2.0  (or kill its pid from run.json)
name: demo-recorder
team: demo
scenario: ../scenarios/stand.yaml
mode: lockstep
lockstep_timeout_ms: 200
services:
  recorder:
    role: recorder
    restart: on-failure   # a killed recorder comes back (backoff restart_backoff_s), in a new file
  simhost:
    role: simhost
    depends_on:
      recorder: {condition: service_healthy}  # recording from tick 0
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
