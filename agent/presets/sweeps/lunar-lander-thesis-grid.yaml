# The thesis's PCN grid on the continuous lunar lander (appendix B, table 7), deterministic variant:
# 2^6 = 64 configurations of 100,000 steps each, one seed, as in the thesis's first search (figure 17).
# That search used a static exploration rate and no tanh output layer; the thesis later added both a
# decaying noise ratio and tanh, which is what made the lander land (figure 15). Delete the four
# exploration/tanh lines under `fixed` to search with those improvements (the preset's values).
name: lunar-lander-thesis-grid
env: mo-lunar-lander-continuous-deterministic-v0
steps: 100000
seeds: [0]
search: grid
metric: eval/hypervolume
params:
  learning_rate: [0.001, 0.004]
  batch_size: [256, 64]
  hidden_dim: [64, 256]
  max_buffer_size: [600, 6000]
  num_step_episodes: [10, 100]
  num_model_updates: [50, 200]
fixed:
  noise_strategy: gaussian
  noise_start: 0.1
  exploration_cutoff: 0
  tanh_output: false
  eval_every: 20000
