# The thesis's PCN grid on the continuous mountain car (appendix B, table 9), deterministic variant:
# 3 * 3 * 3 * 2^6 = 1,728 configurations. "Noise" is the starting noise ratio (noise_start) and
# "Exploration Cutoff" the step where its linear decay (appendix A.1) reaches the floor, 0 here.
# The longest cutoff is 1,000,000 steps, so every trial runs that long: on one machine this grid is
# weeks of compute, which is what --address and a Ray cluster are for.
# The thesis explored with additive noise from uniform warm-up episodes and never climbed the hill;
# the preset's pink noise (noise_strategy: pink, random_episodes_noise: pink) is the alternative.
name: mountain-car-thesis-grid
env: mo-mountaincarcontinuous-deterministic-v0
steps: 1000000
seeds: [0]
search: grid
metric: eval/hypervolume
params:
  learning_rate: [0.01, 0.001, 0.004]
  exploration_cutoff: [100000, 300000, 1000000]
  noise_start: [0.1, 0.3, 0.0]
  num_er_episodes: [20, 100]
  batch_size: [256, 64]
  hidden_dim: [64, 256]
  max_buffer_size: [600, 6000]
  num_step_episodes: [10, 100]
  num_model_updates: [50, 200]
fixed:
  noise_strategy: gaussian
  random_episodes_noise: uniform
  min_exploration_ratio: 0.0
  eval_every: 50000
