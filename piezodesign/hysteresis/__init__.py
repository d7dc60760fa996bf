"""Hysteresis: play operators, Prandtl–Ishlinskii models and their inverses, identification."""
