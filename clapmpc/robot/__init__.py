"""Robots: specs, URDF composition, Pinocchio and MuJoCo models, checks, import."""
