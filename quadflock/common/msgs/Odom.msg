# simhost -> agent i, every tick: base pose and twist (the mocap / state-estimator stand-in).
uint64 tick
float64 sim_time
uint8 robot_id
float64[3] position            # base origin, world frame (m)
float64[4] orientation         # base orientation, w x y z
float64[3] linear_velocity     # world frame (m/s)
float64[3] angular_velocity    # body frame (rad/s)
