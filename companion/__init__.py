"""Companion-computer application: vision, estimation, MPC guidance, mission modes, MAVLink link."""
