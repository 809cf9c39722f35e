"""One router per resource: checkpoints, fronts, baselines, rollouts, runs (and system: health)."""
