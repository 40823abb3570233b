"""Simulation: scenes, tasks, environments, oracle planner, rendering (MuJoCo)."""
