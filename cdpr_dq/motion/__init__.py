"""Waypoints, trajectories (§6), dynamics (§9-11), tension distribution, simulation."""
