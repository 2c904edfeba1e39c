"""Reference predictors sharing the model interface: batch in, (trajectories, probabilities) out."""
