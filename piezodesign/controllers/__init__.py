"""Controllers: sliding mode with RBF estimation, PD/PI, gain design, tuning, stability checks."""
