# agent i -> simhost, every tick, as Unitree's LowCmd: per joint
#   torque = tau + kp (q_des - q) + kd (dq_des - dq), clipped to the motor limits.
uint64 tick                    # the LowState tick this command answers
uint8 robot_id
float64[12] tau                # feed-forward torque (N m), wire order
float64[12] q_des
float64[12] dq_des
float64[12] kp
float64[12] kd
