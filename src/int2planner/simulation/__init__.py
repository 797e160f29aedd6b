"""Closed-loop simulation: the ego controller (LQR tracker + kinematic bicycle) and the world."""
