# The thesis's PCN grid on the continuous convex Deep Sea Treasure (appendix B, table 4):
# 2 * 2 * 2 * 3 * 2 = 48 configurations, one seed each as in the thesis (add seeds to measure the
# spread). The thesis does not state the step budget for CCDST; 100,000 steps is well past where its
# runs converged (figure 11). Exploration as in the thesis: N(0, 1) * 0.1 added to the action.
name: ccdst-thesis-grid
env: ccdst-v0
steps: 100000
seeds: [0]
search: grid
metric: eval/hypervolume
params:
  learning_rate: [0.001, 0.01]
  num_er_episodes: [6, 20]
  num_step_episodes: [10, 100]
  num_model_updates: [50, 100, 200]
  hidden_dim: [64, 256]
fixed:
  noise_strategy: gaussian
  noise_start: 0.1
  exploration_cutoff: 0
  eval_every: 10000
