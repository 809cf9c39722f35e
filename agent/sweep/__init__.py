"""`pcn sweep`: grid and random hyperparameter search over PCN on Ray Tune, locally or on a cluster.

A sweep is one YAML file (the thesis's grids ship in `agent/presets/sweeps/`, and `pcn sweep NAME`
finds them by name):

    name: ccdst-thesis-grid     # optional, default the file's stem; tags the runs in the run store and
                                # names the Ray experiment folder and the best checkpoint (<name>-best)
    env: ccdst-v0               # Gymnasium id; its preset (agent.config.PRESETS) is every trial's base
    steps: 100000               # total_timesteps of each trial (default: the preset's)
    seeds: [0, 1, 2]            # every configuration runs once per seed (default [0])
    search: grid                # grid: every combination of `params`; random: `num_samples` draws
    num_samples: 20             # random only: configurations drawn, each run on every seed
    search_seed: 0              # random only: seed of the draws, so a random sweep can be repeated
    metric: eval/hypervolume    # ranks trials by their final evaluation (any eval/<indicator>)
    mode: max                   # max or min; default min for igd, additive_epsilon,
                                # maximum_utility_loss and sparsity, max otherwise
    cpus_per_trial: 1           # CPUs Ray reserves per trial; also torch's thread count
    params:                     # the searched PCNConfig fields
      learning_rate: [0.001, 0.01]         # a list: grid values, or a uniform choice when random
      noise_start: {low: 0.05, high: 0.5}  # random only: uniform (`log: true`: log-uniform); integer
                                           # fields draw integers with `high` included
    fixed:                      # PCNConfig fields set in every trial, on top of the preset
      eval_every: 10000

A grid sweep runs prod(len(values)) * len(seeds) trials, a random one num_samples * len(seeds).
`env_id`, `seed`, `total_timesteps` and `torch_threads` come from the top-level keys only.

The package, by part (Ray is imported only where a sweep runs):

- `spec.py`: the sweep file: parsing and validation into a `SweepSpec` (no Ray; errors are
  `SweepError`s naming the file and the key);
- `trial.py`: one trial, the Ray worker: a `PCNTrainer` whose callback reports to the driver;
- `driver.py`: the driver's Tune callback, which alone writes the run store (through
  `agent.callbacks.record_run_rows`, as `pcn train` does), the Tuner and its search space, the
  trials' outcomes and the installation of the best checkpoint;
- `ray_session.py`: starting or joining Ray;
- `cli.py`: the `pcn sweep` command.

Data flow (only the driver writes the store): each trial is a Ray Tune function
trainable running a `PCNTrainer` whose callback sends its training rows and evaluations to the driver
with `ray.tune.report`, about once a second and at every evaluation. The driver's `ray.tune.Callback`
writes one run per trial into the run store (run id `<sweep>-<trial id>`, `runs.sweep` = the sweep
name) under the metric names `pcn train` uses, so the dashboard monitors sweep trials like any run.
A trial ends by reporting its checkpoint folder (our format, written by `PCNTrainer.save`), which Ray
keeps in the experiment folder and the run's `checkpoint` names; the best trial's is copied to
`<checkpoints>/<sweep>-best`, which its run names instead.

Resume: Ctrl-C or SIGTERM stops a sweep cleanly (Tune saves its state; open runs are marked
stopped). Running the same sweep again (or with `--resume`) restores the Ray experiment in
`<storage>/<name>`: finished trials are not repeated; trials that were cut off start over (a
trial's checkpoint holds no buffer or optimiser state) as a new run `<run id>-2` next to the stopped
one; failed trials run again only with `--restart-errored`. A changed sweep file is refused, since
Tune cannot change a search space on resume.
"""

from __future__ import annotations

from agent.sweep.cli import register, run_sweep
from agent.sweep.driver import DriverSettings, _driver_callback, driver_callback_class, param_space
from agent.sweep.spec import BUNDLED_SWEEPS, SweepError, SweepSpec, load_sweep, resolve_sweep_path
from agent.sweep.trial import pcn_trial

# `_driver_callback` and `pcn_trial` stay importable here: Ray's tuner.pkl of a sweep started
# before the package split names them as agent.sweep attributes, and a resume unpickles them.
__all__ = [
    "BUNDLED_SWEEPS",
    "DriverSettings",
    "SweepError",
    "SweepSpec",
    "_driver_callback",
    "driver_callback_class",
    "load_sweep",
    "param_space",
    "pcn_trial",
    "register",
    "resolve_sweep_path",
    "run_sweep",
]
