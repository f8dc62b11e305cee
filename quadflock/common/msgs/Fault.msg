# An injected fault (common/faults.py, ops/chaos.py), on qf/<team>/faults, so a replay shows it.
float64 sim_time               # the injector's clock when the fault was applied (s)
float64 wall_time              # unix time (s)
string injector                # who applied it, e.g. agent/1 (its transport), chaos
string kind                    # delay | drop | partition | kill | stall | resume
string key                     # the sample's key expression, or the process hit (agent/2)
string spec                    # the spec it came from, e.g. drop plan:30%
uint64 seq                     # the sample's index on its key at the injector (0 for process faults)
float64 delay_s                # added delay (delay faults), else 0
