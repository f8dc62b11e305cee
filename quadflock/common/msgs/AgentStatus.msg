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
uint32 rejected_lowstate       # rejected_messages by the topic they arrived on
uint32 rejected_odom
uint32 rejected_plan
uint32 rejected_obstacles
uint32 rejected_clock
uint32 worst_plan_age_steps    # the stalest live neighbour plan the NMPC used, steps beyond OSDCP's one
float64 worst_plan_age_s       # that plan's age when used, stamp to use (s): (steps + 1) * ts
float64 consensus_cost         # w sum_k<N U(x_k, p_hat_k), eq. 15's consensus term on the newest plan (0: none)
string rejected_reasons         # rejected_messages by topic and reason: "<topic>.<reason>=<n>,..." (sorted)
uint32 nmpc_timeouts            # NMPC steps the planner child did not answer within its time bound (no plan published)
uint32 wbc_fallbacks            # WBC ticks whose QP (and its relaxed form) did not solve within its iteration cap
uint32 nmpc_accel_releases      # NMPC steps solved without the acceleration bound (it yields to the HOCBF)
uint32 nmpc_overruns            # plans (context, solve, packet) that took longer than the step they plan, nmpc.ts_s
uint32 wbc_stale_plan_ticks     # WBC ticks commanded past the own plan's horizon (its last knot held: a late NMPC)
uint32 wbc_held_ticks           # ticks answered with the previous WBC solve's command (wbc.hold_ticks > 1)
uint32 nmpc_fallbacks           # NMPC steps whose plan is the fallback (the solve failed: the previous plan shifted)
string nmpc_fallback_reason      # the latest fallback's plan time and the solver's reason, "<t> s: <why>" ("" : none yet)
