"""Drone shows: safety checks on plans and MuJoCo runs, the straight-line baseline, export."""
