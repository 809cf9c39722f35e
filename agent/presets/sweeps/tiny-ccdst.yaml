# A two-trial sweep that finishes in seconds: the sweep test runs it, and it is a quick check that
# Ray, the run store and the best checkpoint work on a new machine (`pcn sweep tiny-ccdst`).
name: tiny-ccdst
env: ccdst-v0
steps: 400
seeds: [0]
search: grid
metric: eval/hypervolume
params:
  learning_rate: [0.001, 0.01]
fixed:
  num_er_episodes: 10
  num_step_episodes: 5
  num_model_updates: 5
  batch_size: 64
  hidden_dim: 32
  eval_every: 200
  eval_max_points: 10
