# simhost -> all, 100 Hz (and on every change of state).
uint64 tick
float64 sim_time
string mode                    # lockstep | realtime
string state                   # waiting | running | finished | aborted
