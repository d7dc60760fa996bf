"""Studies: the paper's experiments on the simulated stage and the design report."""
