# agent i -> all agents, every NMPC step (100 Hz): the OSDCP message.
# At step t an agent uses its neighbours' plans stamped t-1 (paper Sec. III, OSDCP).
uint64 step                    # NMPC step t; sim tick = step * ticks_per_step
float64 sim_time
uint8 agent_id
uint16 horizon                 # N
float64 ts                     # s between predicted states
float64[] x                    # (N+1) x 12 row-major: p (3), p_dot (3), Theta ZYX (3), omega body (3)
float64[] u                    # N x 12 row-major: world-frame GRFs, legs FL, FR, RL, RR
uint8 status                   # STATUS_* below
string solver
float64 solve_ms
uint8 STATUS_OPTIMAL=0
uint8 STATUS_ACCEPTABLE=1
uint8 STATUS_FALLBACK=2        # solver failed; this is the shifted previous solution
uint8 STATUS_PLACEHOLDER=3     # no optimiser ran: the measured state repeated (foundation)
