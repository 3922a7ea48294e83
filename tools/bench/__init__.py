"""Bench runners: the closed loop in simulated time, sim/demo, HIL across processes, timing, the vcan VM."""
