"""Small helpers shared by the environment layer (and imported by agents)."""
