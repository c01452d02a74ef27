# xMate7: kinematics and limits from the vendor RCI manual (its DH and joint-limit tables);
# inertial parameters ESTIMATED (the manual gives none; public URDFs mark theirs as not correct).
# Replace the `links` block with identified parameters to change the dynamic model; no code change needed.
model: xMate7
joints: 6
# 7-wide wire arrays: the slot each joint occupies (inferred for 6-joint arms: slots 0-5, 6 unused)
wire_slots: [0, 1, 2, 3, 4, 5]
dh:  # standard DH: T_i = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i); metres and radians
  a: [0.0, 0.4375, 0.0, 0.0, 0.0, 0.0]
  alpha: [-pi/2, 0, pi/2, -pi/2, pi/2, 0]  # pi is read as math.pi
  d: [0.404, 0.0, 0.0, 0.4125, 0.0, 0.2755]
  theta: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
limits:  # manual section 4
  q_max_deg: [170, 120, 120, 170, 120, 360]
  q_min_deg: [-170, -120, -120, -170, -120, -360]
  dq_max: [2.175, 2.175, 2.175, 2.61, 2.61, 2.61]        # rad/s
  ddq_max: [15, 7.5, 10, 15, 15, 20]     # rad/s^2
  dddq_max: [5000, 3500, 5000, 7500, 7500, 7500]   # rad/s^3
  tau_max: [85, 85, 85, 36, 36, 36]     # Nm
  dtau_max: [1500, 1500, 1500, 1000, 1000, 1000]   # Nm/s
setter_maxima:  # what the vendor's own client clamps setter arguments to
  collision_threshold: [75, 75, 45, 30, 30, 20]   # Nm
  joint_impedance: [3000, 3000, 3000, 300, 300, 300]                # Nm/rad
  payload_mass: 7   # kg
inertia_source: >-
  Estimated, not measured. Each link is a solid cylinder of radius 0.055 m along its DH
  segment (a_i, d_i), or a sphere of that radius at the joint when the segment is empty;
  link masses chosen by hand to total the order of the arm's moving mass. Good enough for
  a simulator that behaves plausibly and for gravity compensation of the simulated arm;
  a real arm needs identified parameters here.
links:  # per moving link i, in the frame of joint i after its rotation (before the DH transform)
  - {mass: 4.5, com: [0.0, 0.0, 0.202], inertia: [0.064609, 0, 0, 0, 0.064609, 0, 0, 0, 0.006806]}  # link 1
  - {mass: 5.0, com: [0.21875, 0.0, 0.0], inertia: [0.007563, 0, 0, 0, 0.083534, 0, 0, 0, 0.083534]}  # link 2
  - {mass: 2.6, com: [0.0, 0.0, 0.0], inertia: [0.003146, 0, 0, 0, 0.003146, 0, 0, 0, 0.003146]}  # link 3
  - {mass: 2.6, com: [0.0, 0.0, 0.20625], inertia: [0.038833, 0, 0, 0, 0.038833, 0, 0, 0, 0.003933]}  # link 4
  - {mass: 1.7, com: [0.0, 0.0, 0.0], inertia: [0.002057, 0, 0, 0, 0.002057, 0, 0, 0, 0.002057]}  # link 5
  - {mass: 0.6, com: [0.0, 0.0, 0.13775], inertia: [0.004249, 0, 0, 0, 0.004249, 0, 0, 0, 0.000907]}  # link 6
