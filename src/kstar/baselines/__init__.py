"""Baselines that run other projects' own code (LeRobot's ACT), reached through kstar's interfaces."""
