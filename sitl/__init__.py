"""PX4-style software-in-the-loop autopilot: 6-DOF quadrotor, cascade INDI, moving platform, MAVLink."""
