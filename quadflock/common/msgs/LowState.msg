# simhost (or a hardware bridge) -> agent i, every tick (1 kHz).
# Joint arrays use the wire order FL, FR, RL, RR; per leg hip, thigh, calf.
uint64 tick                    # sim tick k; LowCmd k answers it
float64 sim_time               # s
uint8 robot_id
float64[12] q                  # joint positions (rad)
float64[12] dq                 # joint velocities (rad/s)
float64[12] tau_est            # applied joint torques (N m)
float64[4] imu_quaternion      # trunk orientation, w x y z
float64[3] imu_gyroscope       # trunk angular velocity, body frame (rad/s)
float64[3] imu_accelerometer   # proper acceleration, body frame (m/s^2)
bool[4] foot_contact           # wire order
float64[4] foot_force          # contact normal force per foot (N)
