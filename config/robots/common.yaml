# Values shared by all four xMate models.
cartesian_limits:  # the vendor RCI manual's Cartesian limits table: translation (m, m/s, ...), rotation (rad, rad/s, ...)
  dp_max: [1.0, 2.5]
  ddp_max: [10.0, 10.0]
  dddp_max: [5000.0, 5000.0]
setter_maxima:  # what the vendor's own client clamps setter arguments to
  cartesian_impedance: [3000, 3000, 3000, 300, 300, 300]   # N/m x3, Nm/rad x3
  desired_wrench: [60, 60, 60, 30, 30, 30]                 # N x3, Nm x3 (absolute value)
  filter_frequency: [0.0, 1000.0]                          # Hz; 1000 = off
cycle_time: 0.001   # s, the RCI real-time period
