"""Simulator processes as bus services: physics (owns time), SITL flight controller."""
