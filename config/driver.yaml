# Parameters of the rci_driver node (ROS 2 parameter file).
#
# The node reads this file as its defaults when it is started without a parameter file; with
#   ros2 run rci_driver driver --ros-args --params-file my_driver.yaml
# (or python -m rci_driver.node --ros-args --params-file ...) a file of this layout overrides
# them, and -p name:=value overrides single ones. Every value is checked at start; a bad one stops
# the node with a message naming the parameter and its allowed range.
# Units are SI (m, rad, s, N, Nm, Hz). Joint arrays have one value per joint: 7 for xMatePro3 /
# xMatePro7, 6 for xMate3 / xMate7 (change them together with robot_model).

rci_driver:
  ros__parameters:
    # ---- connection ------------------------------------------------------------------------
    # The default is the built-in simulator (python -m rci_driver.sim listens on 127.0.0.2).
    # A real xMate's direct-connect port is 192.168.0.160: set robot_address to that.
    robot_address: "127.0.0.2"       # the controller
    robot_port: 1337                 # RCI port entered on the HMI: TCP commands and the UDP stream
    local_address: "127.0.0.1"       # this PC's address the 1 kHz state arrives on (real robot:
                                     # the PC's address on the robot cable, or 0.0.0.0 for any)
    local_port: 1337                 # UDP port the controller streams to (the HMI's RCI port)
    state_source_port: -1            # RobotState accepted only from the controller's address
                                     # and this port: -1 = robot_port, 0 = any port (if the
                                     # diagnostics count every state as a rejected source)
    robot_model: "xMatePro7"         # xMatePro3 | xMatePro7 (7 joints) | xMate3 | xMate7 (6 joints)
    tcp_timeout: 2.0                 # s to wait for the reply to a TCP command (0.1..30)
    state_timeout: 2.0               # s to wait for the first RobotState at start (0.1..60)
    motor_power_at_start: false      # switch the drives on after connecting

    # ---- names -----------------------------------------------------------------------------
    joint_prefix: ""                 # joint names are <joint_prefix>joint1 .. joint<n>; also the
                                     # prefix of every URDF link and TF frame (<p>base_link ..)
    base_frame: "base_link"          # frame_id of joint-independent data in the robot's base
    tcp_frame: "tcp"                 # child frame of the TCP (tcp_pose is in base_frame)
    fc_frame: "fc_frame"             # frame_id of wrench_fc (the force-control / stiffness frame)

    # ---- publish rates, Hz: 0 = off, at most 1000 (the state arrives at 1 kHz; the rate is
    # ---- reached by publishing every k-th state, k = round(1000 / rate)). Changeable at run
    # ---- time with `ros2 param set`.
    joint_states_rate: 100.0         # sensor_msgs/JointState on joint_states
    robot_state_rate: 100.0          # rci_msgs/RobotState on robot_state
    wrench_rate: 100.0               # geometry_msgs/WrenchStamped on wrench and wrench_fc
    tcp_pose_rate: 100.0             # geometry_msgs/PoseStamped on tcp_pose
    tf_rate: 100.0                   # tf2_msgs/TFMessage on /tf: at most this rate, each with a
                                     # joint_states message (same state and stamp), so at most
                                     # joint_states_rate (robot_state_publisher's
                                     # publish_frequency; its default is 20)
    io_rate: 10.0                    # rci_msgs/IOState on io; also the TCP polling rate of the
                                     # digital inputs, motor power and safety stop (keep it low:
                                     # TCP is not the 1 kHz path; at most 100)
    diagnostics_rate: 1.0            # diagnostics, link_statistics and controller_state (<= 100)

    # ---- controllers -----------------------------------------------------------------------
    controller: ""                   # plugin started at start-up ("": none; needs the motors on)
    controllers:                     # per-plugin parameters: controllers.<plugin>.<name>
      joint_position:
        speed_factor: 0.5            # share of the joint velocity/acceleration/jerk limits (0.001..1)
        trajectory_rate: 100.0       # Hz at which a JointTrajectory is sampled into targets
      joint_impedance:
        speed_factor: 0.5
        stiffness: [1500.0, 1500.0, 1500.0, 1500.0, 150.0, 150.0, 150.0]  # Nm/rad per joint
      cartesian_pose:
        speed_factor: 0.3            # share of the Cartesian velocity/acceleration/jerk limits
      cartesian_impedance:
        speed_factor: 0.3
        stiffness: [1500.0, 1500.0, 1500.0, 150.0, 150.0, 150.0]  # N/m x3, Nm/rad x3
        wrench: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]                    # N x3, Nm x3 at start
      joint_torque:
        command_timeout: 0.1         # s without a command before the torque ramps to zero
      hand_guiding:
        space: "cartesian"           # joint | cartesian
        type: "free"                 # translation | rotation | free (joint space: free only)

    # ---- sent to the controller at connect (apply: false leaves the controller's setting) --
    at_connect:
      collision:
        apply: false
        thresholds: [75.0, 75.0, 60.0, 45.0, 30.0, 30.0, 20.0]  # Nm per joint, 0..model maximum
      joint_impedance:
        apply: false
        stiffness: [3000.0, 3000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0]  # Nm/rad per joint
      cartesian_impedance:
        apply: false
        stiffness: [3000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0]  # N/m x3, Nm/rad x3
      tcp:
        apply: false
        position: [0.0, 0.0, 0.0]      # TCP in the flange frame, m
        orientation: [0.0, 0.0, 0.0, 1.0]  # quaternion x y z w (unit)
      load:
        apply: false
        mass: 0.0                      # kg, 0..payload maximum of the model (3 kg / 7 kg)
        center: [0.0, 0.0, 0.0]        # centre of mass in the flange frame, m
        inertia: [0.0, 0.0, 0.0]       # kg m^2: 3 diagonal values or 9 row-major
      filters:
        apply: false
        joint_position_hz: 1000.0      # controller-side command low-pass, Hz (1000 = off)
        cartesian_position_hz: 1000.0
        torque_hz: 1000.0
        torque_sensor_hz: 1000.0       # SetTorqueFilterCutOffFrequency, Hz

    # ---- recording (written by the recorder; declared here so one file configures all) ------
    recording:
      enabled: true                  # write an MCAP bag per session: every loop cycle (state,
                                     # command, response time), every published topic, service
                                     # call and log line, parameters, robot model
      folder: "recordings"           # relative to the working directory
      compression: "zstd"            # the bag's chunks: zstd (smallest), lz4 (a quarter of
                                     # zstd's CPU, bags ~1.25x larger) or none

    # ---- real-time loop (runs in a child process of its own) -------------------------------
    realtime:
      priority: 80                   # SCHED_FIFO priority of the 1 kHz loop, 1..99 (0 = normal)
      cpu: -1                        # pin the loop to this CPU (-1: not pinned)
      publisher_priority: 1          # SCHED_FIFO priority of the thread that publishes the
                                     # states (joint_states, robot_state, ...; 0 = normal):
                                     # below the loop's, above every normal process, so the
                                     # topics are not late behind them (with a busy process per
                                     # core, moving: latency p99 4.2 ms instead of 7.9, 19
                                     # states skipped a second instead of 233). Normal when the
                                     # loop's priority is 0. At SCHED_FIFO it sleeps at least
                                     # half as long as it worked: at most 2/3 of a core
      spin_us: 150.0                 # busy-poll this long before each state is due (its place
                                     # on the grid the states arrive on) instead of sleeping (a
                                     # halted CPU wakes late and cold; costs about this share of
                                     # a core while moving; 0: always sleep)
      idle_poll: false               # spend every CPU's idle time polling (one SCHED_IDLE
                                     # process per CPU, preempted by any other task) instead
                                     # of halting: in a VM a halted vCPU takes 0.3-1.8 ms to
                                     # wake for the state or the spin's timer. Every core then
                                     # reads 100 % busy, and a host may take a VM's vCPUs away
                                     # more often (rci_driver/realtime/idle_poll.py: measured)
      cutoff_hz: 100.0               # command low-pass before sending (1000 = off), Hz
      on_controller_error: "stop"    # stop: a faulty controller brings the arm to rest;
                                     # hold: hold that cycle and keep calling it
