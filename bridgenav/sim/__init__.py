"""Simulated bridges, depth camera and robot kinematics for tests and demos."""
