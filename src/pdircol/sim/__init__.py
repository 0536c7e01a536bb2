"""MuJoCo: the physics model built from the robot's URDF and the closed-loop simulation of a plan."""
