"""The simulated bimanual benchmark (MuJoCo through robosuite)."""
