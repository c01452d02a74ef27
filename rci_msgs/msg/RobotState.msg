# The robot's state as the RCI controller streams it at 1 kHz (rci-wire.md section 4), one message
# per published sample. Joint arrays hold the arm's n joints (7 for xMatePro3/xMatePro7, 6 for
# xMate3/xMate7), not the wire's 7-wide slots. Field names are the wire's, with "toolTobase_"
# written "tool_to_base_". Poses are 4x4 homogeneous matrices in row-major order (translation at
# indices 3, 7, 11), the TCP relative to the base. Enumerations use the wire's 0-based numbering.

std_msgs/Header header          # stamp: when the driver received the state; frame_id: the base frame
string model                    # robot model, e.g. "xMatePro7"
uint64 message_id               # the controller's cycle counter (increments by one per ms)

# Joint space (n values each)
float64[] q                     # measured joint positions, rad
float64[] q_c                   # commanded joint positions, rad
float64[] dq_m                  # measured joint velocities, rad/s
float64[] dq_c                  # commanded joint velocities, rad/s
float64[] ddq_c                 # commanded joint accelerations, rad/s^2

# Cartesian space
float64[16] tool_to_base_pos_m  # measured TCP pose in the base frame, row-major 4x4 (m)
float64[16] tool_to_base_pos_c  # commanded TCP pose in the base frame, row-major 4x4 (m)
geometry_msgs/Pose tcp_pose     # tool_to_base_pos_m as position (m) + unit quaternion
float64[6] tool_to_base_vel_c   # commanded TCP twist: vx vy vz (m/s), wx wy wz (rad/s)
float64[6] tool_to_base_acc_c   # commanded TCP acceleration: m/s^2 x3, rad/s^2 x3

# Elbow (arm angle psi; meaningful on 7-joint arms only, 0 on 6-joint arms)
float64 psi_m                   # measured elbow angle, rad
float64 psi_c                   # commanded elbow angle, rad
float64 psi_vel_c               # commanded elbow angular velocity, rad/s
float64 psi_acc_c               # commanded elbow angular acceleration, rad/s^2

# Torques (n values each unless noted)
float64[] tau_m                 # measured link-side joint torques, Nm
float64[] tau_m_filtered        # measured joint torques after the controller's filter, Nm
float64[] tau_c                 # commanded joint torques, Nm
float64[] tau_vel_c             # commanded joint torque rates, Nm/s
float64[6] tau_ext_in_base      # estimated external wrench in the base frame: N x3, Nm x3
float64[6] tau_ext_in_stiff     # estimated external wrench in the stiffness (TCP) frame: N x3, Nm x3

# Motor side (n values each)
float64[] theta_m               # measured motor positions, rad (as the controller reports them)
float64[] theta_vel_m           # measured motor velocities, rad/s
float64[] motor_tau             # measured motor torques, Nm
float64[] motor_tau_filtered    # filtered motor torques, Nm

# Errors: errors[i] is error bit i of the wire (manual section 6); error_names lists the names of
# the bits that are set (e.g. "kCollision"), in bit order.
uint8 N_ERRORS=20
bool[20] errors
string[] error_names

float64 control_command_success_rate  # share of the last cycles whose command arrived in time, 0..1

# motion_generator_mode, as the RobotState numbers it (StartMove's Cartesian position 2 shows as 3)
uint8 MOTION_GENERATOR_IDLE=0
uint8 MOTION_GENERATOR_JOINT_POSITION=1
uint8 MOTION_GENERATOR_JOINT_VELOCITY=2
uint8 MOTION_GENERATOR_CARTESIAN_POSITION=3
uint8 MOTION_GENERATOR_CARTESIAN_VELOCITY=4
uint8 motion_generator_mode

# controller_mode
uint8 CONTROLLER_JOINT_POSITION=0
uint8 CONTROLLER_CARTESIAN_POSITION=1
uint8 CONTROLLER_JOINT_IMPEDANCE=2
uint8 CONTROLLER_CARTESIAN_IMPEDANCE=3
uint8 CONTROLLER_TORQUE=4
uint8 CONTROLLER_OTHER=5
uint8 controller_mode

# robot_mode
uint8 ROBOT_MODE_OTHER=0
uint8 ROBOT_MODE_IDLE=1
uint8 ROBOT_MODE_MOVE=2
uint8 ROBOT_MODE_GUIDING=3
uint8 ROBOT_MODE_REFLEX=4
uint8 ROBOT_MODE_USER_STOPPED=5
uint8 ROBOT_MODE_AUTOMATIC_ERROR_RECOVERY=6
uint8 robot_mode

# Not in the UDP state: the driver's latest answers to GetMotorState / GetSafetyStopState (TCP).
bool motor_power                # motors powered
uint8 SAFETY_STOP_NONE=0        # safety_stop, wire numbering (the manual's prose adds one)
uint8 SAFETY_STOP_ESTOP=1
uint8 SAFETY_STOP_GSTOP=2
uint8 safety_stop
bool connected                  # the driver receives states (false: the values above are stale)
