"""The 2-axis stage: plant model, linearised models, the closed-loop simulator, dynamics fit."""
