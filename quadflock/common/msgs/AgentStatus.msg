# agent i -> all, 10 Hz.
float64 sim_time
uint8 agent_id
string mode                    # e.g. stand-up, stand, placeholder-plan, damping
string controller
quadflock_msgs/TimingStats nmpc_solve_ms
quadflock_msgs/TimingStats wbc_tick_ms
uint32 deadline_misses
bool feasible
uint32 rejected_messages
string note
