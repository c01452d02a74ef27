# One cycle of the driver's 1 kHz real-time loop, as the recorder stores it (topic /rci/loop):
# the state the controller sent, the command the driver answered it with, and how long that took,
# so that commanded and measured values can be compared cycle by cycle.
# Joint arrays hold the arm's n joints (not the wire's 7 slots). Poses are row-major 4x4 (the TCP
# in the base frame, translation at indices 3, 7, 11). Enumerations use the wire's numbering
# (see RobotState.msg).

std_msgs/Header header          # stamp: when the driver received the state; frame_id: base frame
uint64 message_id               # the state's cycle counter (the command echoes it)
bool command_sent               # a command answered this state (false while idle; then the
                                # commanded fields below are zero)
int64 response_ns               # state received -> command sent, ns; -1 when none was sent

# Measured: from the state
float64[] q                     # joint positions, rad
float64[] dq_m                  # joint velocities, rad/s
float64[] tau_m                 # link-side joint torques, Nm
float64[16] pose_m              # TCP pose (toolTobase_pos_m), m
float64 psi_m                   # elbow angle, rad (7-joint arms; 0 otherwise)
float64[6] tau_ext_in_base      # estimated external wrench in the base frame: N x3, Nm x3
bool[20] errors                 # the state's error bits (bit i = wire error bit i)
float64 control_command_success_rate  # the controller's share of commands that arrived in time
uint8 robot_mode
uint8 controller_mode
uint8 motion_generator_mode

# Commanded: the command the driver sent for this state
float64[] q_c                   # joint positions, rad (joint position / joint impedance modes)
float64[16] pose_c              # TCP pose (Cartesian modes), m
bool psi_valid                  # psi_c is meant (Cartesian modes, 7-joint arms)
float64 psi_c                   # elbow angle, rad
float64[] tau_c                 # joint torques, Nm (torque mode)
bool motion_generation_finished
