# Simple visual and collision geometry of the URDF that rci_driver.description generates from
# robots/<model>.yaml (kinematics, inertias and limits come from there). Metres; colours RGBA 0..1.
# Each moving link gets a cylinder around its joint axis and one cylinder along each non-empty
# part of its DH segment (d along the joint axis, then a along the link's x axis); the flange a
# thin disc. The estimated inertias in robots/*.yaml assume the same radius.
link_radius: 0.055          # cylinders along the DH segments
joint_radius: 0.06          # cylinder around each joint axis
joint_length: 0.13          # its length along the axis
flange_radius: 0.04         # the flange disc, on the flange frame's -z side
flange_length: 0.01
link_color: [0.86, 0.87, 0.89, 1.0]
joint_color: [0.24, 0.27, 0.31, 1.0]
