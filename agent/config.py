"""One configuration dataclass for a PCN training run, and presets per environment.

The presets come from the thesis's hyperparameter grids (appendix B, tables 4, 7 and 9) where a
grid names a value; the rest (scaling factors, maximum returns, exploration schedules) are chosen
for the return and horizon ranges of each environment and documented next to the value.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import textwrap
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, get_args, get_origin

NoiseStrategy = Literal["none", "mix", "feedback", "uniform", "gaussian", "epsilon", "pink"]
NOISE_STRATEGIES: tuple[str, ...] = get_args(NoiseStrategy)
SampleBy = Literal["episode", "step"]
WarmupNoise = Literal["uniform", "pink"]


@dataclass
class PCNConfig:
    """Everything that determines a PCN training run (together with the seed)."""

    env_id: str = "ccdst-v0"
    """Gymnasium id of the training environment (any mo-gymnasium id works)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments passed to `gymnasium.make`."""
    total_timesteps: int = 20_000
    """Environment steps to train for (random warm-up episodes included)."""
    seed: int = 0
    """Seed of the one numpy Generator, torch and the environments."""

    learning_rate: float = 1e-3
    """Adam learning rate (the schedule's starting rate)."""
    learning_rate_schedule: Literal["constant", "linear", "cosine"] = "constant"
    """How the learning rate falls over the budget: "constant" keeps it; "linear" and "cosine" take it
    from `learning_rate` at `learning_rate_decay_start` of the budget down to `learning_rate_final` of
    it at `total_timesteps` (agent/optim.py:scheduled_learning_rate)."""
    learning_rate_decay_start: float = 0.5
    """Share of `total_timesteps` after which a decaying schedule starts to fall (0: from the start)."""
    learning_rate_final: float = 0.1
    """A decaying schedule's last rate, as a share of `learning_rate`."""
    batch_size: int = 256
    """(episode, timestep) pairs per model update."""
    hidden_dim: int = 64
    """Width of the state and command embeddings and the head."""
    num_er_episodes: int = 20
    """Random episodes that fill the buffer before training; also the number of top episodes
    commands are drawn from."""
    num_step_episodes: int = 10
    """Episodes collected (in lock-step, one environment each) per training iteration."""
    num_model_updates: int = 50
    """Gradient steps per training iteration."""
    max_buffer_size: int = 100
    """Episodes kept in the buffer after pruning by dominating score."""
    gamma: float = 1.0
    """Discount of the returns-to-go the model is conditioned on."""
    max_return: list[float] | None = None
    """Per-objective upper bound of desired returns (None: the best return the environment's reward
    space and time limit allow, see agent/envs/mo_gym.py; an error where they are unbounded)."""
    scaling_factor: list[float] | None = None
    """Per-objective multiplier of the desired return, then of the horizon (length reward_dim + 1).
    None: one over the largest return magnitude the reward space allows, and one over the time limit
    (an error where they are unbounded)."""
    horizon_decrement: float = 2.0
    """How much shorter than the chosen episode the next command's horizon is."""
    command_per_episode: bool = True
    """Each episode of an iteration gets its own command; False gives every episode of an iteration
    the same one, as the original PCN does."""
    sample_by: SampleBy = "episode"
    """How updates draw (episode, timestep) pairs: "episode" picks an episode uniformly, then a
    timestep in it (the original PCN: a 1000-step episode counts as much as a 50-step one);
    "step" picks uniformly among all stored steps (a long episode weighs by its length)."""
    front_fraction: float = 0.0
    """Share of each update's batch drawn from the buffer's non-dominated episodes (one per distinct
    return, the episodes evaluation asks for), the rest as `sample_by` says. The front is a few
    percent of the buffer, so with 0 (the original PCN) its episodes are fitted no better than any
    other; in a deterministic environment a close fit of a front episode is what lets the greedy
    policy conditioned on its return repeat it."""
    polish_updates: int = 0
    """Gradient steps on the evaluated commands' own episodes (the buffer's non-dominated ones, drawn
    as `polish_sample_by` says) before each evaluation, in the training network (0: off). Asked the
    return of a front episode, a deterministic environment repeats it only where the network
    reproduces that episode's actions step after step; these steps fit them closely, so the evaluated
    (and kept, and saved) network delivers the front it shows."""
    polish_copy: bool = False
    """Polish a copy of the network rather than the training network: each evaluation's polishing
    starts from the training weights, is evaluated (and kept, and saved if it is the last), and
    training resumes from the weights and optimiser state it had, drawing its batches as if nothing
    had been polished, so the exploring episodes are the unpolished network's (needs
    `polish_updates`). Without evaluations charged to the budget the run collects exactly what the
    unpolished run collects; with them (`keep_best`) the copy's rollouts are charged, so the step
    count, and with it the noise schedule, moves a little differently from an unpolished run's."""
    polish_sample_by: SampleBy = "step"
    """How polishing draws from the front's episodes: "step" (every stored step equally likely, so a
    long episode weighs by its length) or "episode" (each episode equally likely, then a step in it,
    so a 50-step crash weighs as much as a 1,000-step hover)."""
    eval_episodes_to_buffer: bool = False
    """The evaluations' greedy rollouts join the buffer as episodes (their steps charged to the
    budget, as `keep_best` charges them), so the front can hold outcomes of the network's own
    greedy actions, which a network fits far more closely than exploration noise, beside the
    exploring episodes."""
    ema_decay: float = 0.0
    """Decay of an exponential moving average of the weights, which then acts everywhere outside the
    gradient step: collection, evaluation and the saved checkpoint (0: off, the network itself acts).
    It smooths out the update-to-update jitter a high learning rate leaves in the actions."""
    crowding_threshold: float = 0.2
    """Episodes whose crowding distance is at most this are penalised when pruning."""
    action_head: Literal["mse", "bins", "mixture"] = "mse"
    """How continuous actions are learned: "mse" regresses one action vector (the thesis's head);
    "bins" learns a categorical distribution per action dimension over `action_bins` evenly spaced
    values between the bounds, by cross-entropy, and acts on its most likely bin, so where episodes
    in one state took different actions for one command it picks one of them instead of their mean."""
    action_bins: int = 0
    """Bins per action dimension of the bins head (0: 21 where the head is bins; unused otherwise)."""
    action_components: int = 0
    """Gaussian components of the mixture head, which models the action vector jointly and acts on
    its most likely component's mean (0: 5 where the head is mixture; unused otherwise)."""
    quantize_actions: bool = False
    """With the bins head: execute and store the bin value nearest to each (noisy) action, and act
    greedily on the most likely bin's value. Every stored episode is then one the greedy policy can
    repeat exactly, as with discrete actions, where exploration noise otherwise writes actions into
    the buffer that no deterministic policy reproduces."""
    normalize_observations: bool = False
    """Shift and scale observations by the mean and standard deviation of the warm-up episodes'
    (fixed from then on and saved with the weights). The state embedding is a sigmoid of a linear
    map: an observation whose scale is tiny (the mountain car's velocity spans 0.14) barely moves it
    otherwise, so the policy can hardly tell which way the car is going."""
    command_features: int = 0
    """Random Fourier features of the command (0: the thesis's linear command embedding). The command
    embedding then sees sin and cos of this many random projections of the command, standardised by
    the warm-up episodes' returns-to-go and horizons (fixed from then on and saved with the weights).
    Commands a few hundredths apart then embed far apart, so the network can recall which of several
    episodes from one start state a command asks for (measured on the lander in docs/results.md,
    "Command features")."""
    command_feature_scale: float = 3.0
    """Standard deviation of the command features' random frequencies, per standard deviation of the
    warm-up commands: higher resolves nearer commands and generalises between them less."""
    tanh_output: bool | None = None
    """Bound continuous actions with tanh rescaled to the Box bounds. None: on where bounds are finite;
    False reproduces the thesis's first, unbounded version."""
    clip_targets: bool = True
    """Store the action the environment executed (noise clipped to the bounds) as the regression
    target. False stores the noisy action before clipping, as morl-baselines' PCN does, while the
    environment still gets the clipped one: where exploration pushes past a bound the targets
    overshoot it, so an unbounded (linear) head learns to act past the bound and its greedy action,
    clipped, lands exactly on it instead of approaching it from inside."""
    weight_decay: float = 0.0
    """Adam weight decay."""

    noise_strategy: NoiseStrategy = "gaussian"
    """Exploration noise: none, mix (convex mix with uniform), feedback (convex mix with a random
    state-feedback policy drawn per episode), uniform (additive), gaussian (additive), epsilon (random
    action per dimension with probability = ratio) or pink (temporally correlated)."""
    noise_start: float = 0.1
    """Noise ratio at step 0, in units of half the action range."""
    exploration_cutoff: int = 0
    """Step at which the linear decay reaches the floor (0: constant noise_start)."""
    min_exploration_ratio: float = 0.0
    """Floor of the decayed noise ratio."""
    greedy_episodes: int = 0
    """How many of each iteration's `num_step_episodes` episodes are collected without exploration
    noise: the greedy policy on its command, as evaluation rolls it out. Their returns are outcomes the
    policy can repeat, so where one of them is non-dominated the front's command for it is one the
    policy delivers, and fitting it fits the policy's own behaviour (0: every episode is noisy)."""
    noise_ladder: float = 1.0
    """Spread of the exploring episodes' noise ratios within one collection (continuous actions; 1: one
    ratio for all). The schedule's ratio is the noisiest episode's; the k-th of the n noisy episodes
    (k = 0 .. n-1, after the `greedy_episodes`) explores with ratio * ladder^(-k / (n - 1)), so the
    quietest at 1/ladder of it, as Ape-X spreads its actors' epsilons: a few episodes stay close to
    the episode their command recalls while the others explore as before."""
    noise_beta: float = 1.0
    """Spectral exponent of coloured noise (1 pink, 2 red, 0 white); used by the pink strategy."""
    noise_hold: int = 1
    """Steps of an episode for which the mix strategy holds its uniform draw (1: a fresh draw every
    step, the thesis's). Held draws push one way for a while instead of jittering around the
    policy's action. With the feedback strategy, steps between new random feedback policies (1: one
    policy for the whole episode)."""
    noise_hold_until: int = 0
    """Environment step from which `noise_hold` no longer applies (0: it applies throughout). From that
    step on the mix draws afresh every step and the feedback strategy keeps one policy for the whole
    episode (with feedback: short controllers early, one closed-loop controller an episode late;
    measured on the lander in docs/results.md, "Closed-loop exploring episodes", not adopted)."""
    feedback_gain: float = 2.0
    """Scale of the feedback strategy's random gains: each entry of K is N(0, gain^2 / (d + 1)) for d
    observation dimensions, so for observations of unit scale tanh(K [s; 1]) spans the action range."""
    feedback_share: float = 0.0
    """Share of the mix strategy's episodes that mix with a random feedback policy (the feedback
    strategy's) instead of the uniform draw, chosen per episode (0: none, the thesis's mix)."""
    random_episodes_noise: WarmupNoise = "uniform"
    """Actions of the warm-up episodes: uniform (independent uniform actions) or pink (coloured noise
    across the whole action range), which explores much further in sparse tasks."""

    eval_every: int = 5_000
    """Environment steps between evaluations of the learned front (0: only at the end)."""
    eval_every_late: int = 0
    """Environment steps between evaluations from `eval_late_start` of the budget on (0: `eval_every`
    throughout). With `keep_best`, a denser cadence late in training gives it more networks to keep
    where the lander's landings appear, without paying for early evaluations that rarely win (on the
    lander, every 5,000 from half the budget found no more landing runs: docs/results.md)."""
    eval_late_start: float = 0.5
    """Share of `total_timesteps` from which `eval_every_late` applies."""
    eval_max_points: int = 30
    """Most commands (non-dominated buffer returns) evaluated per evaluation."""
    keep_best: bool = False
    """Keep the best evaluation's policy (by hypervolume) and its commands as the run's result rather
    than the last one's, as PGMORL keeps its archive. The evaluations' environment steps then count
    towards `total_timesteps`, since they decide what the run returns."""
    keep_best_by: Literal["hypervolume", "fidelity"] = "hypervolume"
    """Which evaluation `keep_best` keeps: the highest hypervolume, or, with "fidelity", the one
    that delivers the largest share of its commands among those within 1% of the run's best
    hypervolume (ties: the higher hypervolume). In a deterministic environment a network's
    evaluation is what it does every time, so the share kept is the share it delivers."""
    keep_evaluations: int = 20
    """Evaluations whose networks a recorded run keeps, for time travel (next to the run store, in
    runs/<run id>/evals/<step>/); past it old ones are thinned evenly (0: keep none)."""
    settle_rounds: int = 0
    """Settle the run's front on what the policy delivers, once, after training (and `keep_best`'s
    choice): for each command it misses (by fidelity's 5% test) up to this many nearby commands are
    tried, the command lowered to its outcome, then the outcomes of the tries, and one is taken
    where it is delivered with the same trade-off or with the front's hypervolume no smaller (0:
    off; `agent.evaluation.settle_commands`). The buffer's returns are those of exploring episodes,
    which in a chaotic task no greedy policy repeats; the settled front offers commands it was seen
    to deliver. The metrics keep the evaluated commands' own share as `buffer_fidelity`. The tries
    neither train nor choose the network and are not charged to `total_timesteps`. For
    deterministic environments: on a stochastic one a try is one draw."""
    settle_horizons: int = 0
    """Before `settle_rounds`' lowering, ask each missed command as it is at up to this many nearby
    horizons (2% of its horizon either way, then 4%, ...), taking the first delivered by the same
    rule: where the outcome swings with the horizon, this keeps the front's own trade-off (0: off;
    `agent.evaluation.nearby_horizons`). Applies where `settle_rounds` settles the front (it
    is the switch: `--settle-rounds 0` settles nothing)."""
    eval_command_samples: int = 0
    """Extra commands per evaluation, drawn the way training draws its commands (a top
    non-dominated return with one objective raised by up to one standard deviation); those whose
    greedy rollout reaches a new non-dominated return join the front. 0: the buffer's returns only,
    as the original PCN (and `pcn compare`, for both PCNs) evaluates."""
    num_eval_weights: int = 50
    """Equally spaced weights for the expected-utility indicator."""
    ref_point: list[float] | None = None
    """Hypervolume reference point (None: the environment's documented one, else one below the worst
    return its reward space allows; an error where that is unbounded)."""
    torch_threads: int = 1
    """Torch intra-op threads; one is fastest for these small networks."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PCNConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown config fields: {sorted(unknown)}")
        return cls(**data)

    def validate(self) -> None:
        """Raise ValueError naming the first field whose value is out of range or not a choice."""
        for name, choices in literal_choices(type(self)).items():
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
        positive = ("batch_size", "hidden_dim", "num_er_episodes", "num_step_episodes", "max_buffer_size")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.num_model_updates < 0 or self.total_timesteps < 0 or self.exploration_cutoff < 0:
            raise ValueError("num_model_updates, total_timesteps and exploration_cutoff must be >= 0")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError("gamma must be in [0, 1]")
        if self.noise_hold < 1:
            raise ValueError(f"noise_hold must be >= 1, got {self.noise_hold}")
        if not 0 <= self.command_features <= 4096:  # agent.model.MAX_COMMAND_FEATURES (no torch import here)
            raise ValueError(f"command_features must be in [0, 4096], got {self.command_features}")
        scale = self.command_feature_scale
        if not (math.isfinite(scale) and 0 < scale <= 1000):
            raise ValueError(f"command_feature_scale must be in (0, 1000], got {scale}")
        if not (math.isfinite(self.feedback_gain) and self.feedback_gain > 0):
            raise ValueError(f"feedback_gain must be a positive number, got {self.feedback_gain}")
        if not 0.0 <= self.feedback_share <= 1.0:
            raise ValueError(f"feedback_share must be in [0, 1], got {self.feedback_share}")
        if self.feedback_share > 0 and self.noise_strategy != "mix":
            raise ValueError(f"feedback_share applies to the mix strategy only, not {self.noise_strategy!r}")
        if self.noise_hold > 1 and self.noise_strategy not in ("mix", "feedback"):
            raise ValueError(f"noise_hold applies to the mix and feedback strategies only, not {self.noise_strategy!r}")
        if not (math.isfinite(self.noise_ladder) and 1.0 <= self.noise_ladder <= 1e6):
            raise ValueError(f"noise_ladder must be in [1, 1e6], got {self.noise_ladder}")
        if self.noise_hold_until < 0:
            raise ValueError(f"noise_hold_until must be >= 0, got {self.noise_hold_until}")
        if self.noise_hold_until > 0 and self.noise_hold == 1:
            raise ValueError("noise_hold_until ends a hold, so it needs noise_hold > 1")
        if self.polish_updates < 0:
            raise ValueError(f"polish_updates must be >= 0, got {self.polish_updates}")
        if self.polish_copy and not self.polish_updates:
            raise ValueError("polish_copy needs polish_updates > 0")
        if self.settle_rounds < 0:
            raise ValueError(f"settle_rounds must be >= 0, got {self.settle_rounds}")
        if self.settle_horizons < 0:
            raise ValueError(f"settle_horizons must be >= 0, got {self.settle_horizons}")
        if self.keep_evaluations < 0:
            raise ValueError(f"keep_evaluations must be >= 0, got {self.keep_evaluations}")
        if self.eval_command_samples < 0:
            raise ValueError(f"eval_command_samples must be >= 0, got {self.eval_command_samples}")
        if not 0 <= self.greedy_episodes <= self.num_step_episodes:
            raise ValueError(
                f"greedy_episodes must be in [0, num_step_episodes={self.num_step_episodes}], "
                f"got {self.greedy_episodes}"
            )
        if not 0.0 <= self.front_fraction <= 1.0:
            raise ValueError(f"front_fraction must be in [0, 1], got {self.front_fraction}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.learning_rate <= 0:
            raise ValueError("learning_rate must be positive")
        if self.eval_every < 0 or self.eval_every_late < 0:
            raise ValueError(
                f"eval_every and eval_every_late must be >= 0, got {self.eval_every} and {self.eval_every_late}"
            )
        if not 0.0 <= self.eval_late_start <= 1.0:
            raise ValueError(f"eval_late_start must be in [0, 1], got {self.eval_late_start}")
        if not 0.0 <= self.learning_rate_decay_start < 1.0:
            raise ValueError(f"learning_rate_decay_start must be in [0, 1), got {self.learning_rate_decay_start}")
        if not 0.0 <= self.learning_rate_final <= 1.0:
            raise ValueError(f"learning_rate_final must be in [0, 1], got {self.learning_rate_final}")
        if self.action_head not in ("mse", "bins", "mixture"):
            raise ValueError(f"action_head must be 'mse', 'bins' or 'mixture', got {self.action_head!r}")
        if self.action_components != 0 and not 1 <= self.action_components <= 64:
            raise ValueError(f"action_components must be 0 (default) or in [1, 64], got {self.action_components}")
        if self.action_bins != 0 and not 2 <= self.action_bins <= 1024:
            raise ValueError(f"action_bins must be 0 (default) or in [2, 1024], got {self.action_bins}")
        if self.action_head != "mse" and self.tanh_output:
            raise ValueError(f"tanh_output is for the mse head; the {self.action_head} head must have it off")


# --------------------------------------------------------------------------- the fields, described
def field_types(cls: type = PCNConfig) -> dict[str, Any]:
    """Each dataclass field's resolved type annotation."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def literal_choices(cls: type = PCNConfig) -> dict[str, tuple[Any, ...]]:
    """The allowed values of every field typed as a Literal (a choice field)."""
    return {name: get_args(kind) for name, kind in field_types(cls).items() if get_origin(kind) is Literal}


@functools.cache
def field_docs(cls: type = PCNConfig) -> dict[str, str]:
    """Each field's docstring (the string literal below it in the class body), whitespace collapsed;
    a subclass's fields included. These are the `pcn train --help` texts."""
    docs: dict[str, str] = {}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0]
        assert isinstance(body, ast.ClassDef)
        for node, following in zip(body.body, body.body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[node.target.id] = " ".join(following.value.value.split())
    return docs


# Presets. Values marked "grid" are from the thesis's appendix B for that environment.
PRESETS: dict[str, dict[str, Any]] = {
    "ccdst-v0": {
        "total_timesteps": 30_000,
        "learning_rate": 1e-2,  # grid: 0.001, 0.01
        "num_er_episodes": 20,  # grid: 6, 20
        "num_step_episodes": 10,  # grid: 10, 100
        "num_model_updates": 50,  # grid: 50, 100, 200
        "hidden_dim": 64,  # grid: 64, 256
        "max_buffer_size": 200,
        "max_return": [0.0, 6.0],  # treasures are worth at most 6, time is never positive
        "scaling_factor": [0.2, 0.2, 0.2],  # returns and horizons are at most 6 in magnitude
        "horizon_decrement": 1.0,  # horizons are 1..6: shortening by 2 skips most of them
        # A linear head trained on the unclipped noisy actions (docs/results.md, "CCDST: a linear head on
        # unclipped targets"): the one-step treasure needs the action exactly at its bound, which a tanh head
        # only approaches, and the fronts' misses fall on the cheap side more often.
        "tanh_output": False,
        "clip_targets": False,
        # The quantised bins head (21 headings from 0 to 1, the bounds among them): every stored episode is
        # one the greedy policy replays exactly, so the front no longer swings with the network's last bits
        # (docs/results.md, "CCDST: the quantised bins head"): 0.99 of the true hypervolume on average along
        # training, against 0.92 with the linear regression head.
        "action_head": "bins",
        "quantize_actions": True,
        "noise_strategy": "gaussian",  # the thesis used N(0, 1) * 0.1 added to the action
        "noise_start": 0.1,
        "eval_every": 5_000,
        # The front's commands sit on a cliff edge (docs/results.md, CCDST ablations): evaluations of
        # one run swing between about 0.8 and 1.0 of the true hypervolume, so the run keeps its best.
        "keep_best": True,
    },
    "mo-lunar-lander-continuous-deterministic-v0": {
        # 300k steps, the landing target's budget: with the noise decayed within it, the best evaluation
        # kept and the quantised bins head, 9 of 10 study seeds land, against 3 of 10 with the regression
        # head and 4 of 10 with the mixture (docs/results.md, "Lunar lander at the target's budget").
        "total_timesteps": 300_000,
        "learning_rate": 1e-3,  # grid: 0.001, 0.004
        "batch_size": 256,  # grid: 256, 64
        "hidden_dim": 256,  # grid: 64, 256
        "max_buffer_size": 600,  # grid: 600, 6000
        "num_er_episodes": 20,
        # grid: 10, 100. 50 episodes per iteration of 500 updates: a tenth of the updates per step of
        # 10 episodes, five times the data between updates (docs/results.md, lander tuning).
        "num_step_episodes": 50,
        # grid: 50, 200. Episodes grow to 1,000 steps, so 50 updates per iteration leave the model far
        # behind its buffer (measured at 100k steps, seed 0: expected utility -1.1 with 50, 14.8 with 500).
        "num_model_updates": 500,
        "max_return": [100.0, 300.0, 0.0, 0.0],  # shaping returns above 200 occur in the buffer
        "scaling_factor": [0.01, 0.01, 0.01, 0.01, 0.001],
        # The thesis's decaying convex mix, from pure noise: it puts hovers and landings into the buffer,
        # which Gaussian and pink noise did not (docs/results.md, runs A-F). Mixed not with a uniform draw
        # but with a random state-feedback policy, tanh(K [s; 1]), K drawn afresh every 16 steps of an
        # episode ("feedback", gain 1): an exploring episode is a few dozen short closed-loop controllers.
        # Against the mix's uniform draw held 16 steps (the preset before) on twenty seeds it was not chosen on
        # (0-9, 13-22): settled fronts landing 20 against 18, landings on them 95 against 61, evaluations
        # landing 243 against 119 of 600, median settled expected utility 77.4 against 76.3, fidelity as
        # before; seeds 23-42, run after adopting it, level or behind on 23-32 and landing more on 33-42
        # (forty seeds: 40 fronts landing against 37, 152 landings against 118, expected utility 76.9
        # against 76.35, level where both land; docs/results.md, "Closed-loop exploring episodes").
        # One policy a whole episode repeats the
        # buffer's commands more (0.45-0.75 against 0.20-0.25) but lands on none of seeds 0-2.
        "noise_strategy": "feedback",
        "feedback_gain": 1.0,
        "noise_start": 1.0,
        # Before the feedback policies, the mix's uniform draw held 16 steps: an exploring episode a few
        # dozen steady pushes, which the network repeats, rather than hundreds of jitters. Forty seeds:
        # landing commands repeated 21% against 3.3%, 118 landings on the settled fronts against 66
        # (docs/results.md, "Holding the mix's draw"). The feedback policies are redrawn as often.
        "noise_hold": 16,
        # Every episode starts from one state, so the front's episodes differ at first by their commands
        # alone, a few hundredths apart in the scaled input; the linear command embedding hardly tells
        # them apart (a median 4-9% of a front episode's steps repeated under teacher forcing) and the
        # network repeated 0.20 of the buffer's commands. Random Fourier features of the command (128,
        # frequencies of standard deviation 10 per standard deviation of the warm-up commands) repeat
        # 0.825 on seeds 0-9 and 0.80 on 13-22 (chosen on seeds 10-12, scale 10 against 3; higher on all
        # twenty), every front still landing, the settled expected utility level (77.3 against 77.4), but
        # fewer landings on the settled fronts (64 against 95; docs/results.md, "Command features").
        "command_features": 128,
        "command_feature_scale": 10.0,
        # With the features the network can fit its front's episodes, so polishing on them before each
        # evaluation (the mountain car preset's option, which the linear embedding could not use here)
        # repeats them: 500 steps an evaluation deliver a median 1.00 of the buffer's commands over
        # seeds 0-9 and 13-22 (0.90-1.00; the features alone 0.825), every front landing, more landings
        # on the settled fronts (72 against 64), settled expected utility level (median 78.2 against
        # 77.3, higher on 11 seeds of 20), for 500 gradient steps an evaluation: 1.23x the wall time of
        # the features alone, side by side on seeds 0-9. It does not narrow exploration there (63 landing
        # exploring episodes against 68; polishing a copy instead, `polish_copy`, 50 and fewer landing
        # evaluations; docs/results.md, "Command features", polishing).
        "polish_updates": 500,
        # The network that repeats its front's landings seldom lands once the noise pushes it off one
        # (asked for a landing, 0.5% of its noisy episodes land). Spreading each collection's noise ratios
        # from the schedule's down to a third of it (a ladder, as Ape-X spreads its actors' epsilons) keeps
        # some exploring episodes near what their commands recall: chosen on seeds 10-12 (3 against 10),
        # then on seeds 0-9 and 13-22 against the preset before: 112 landings on the settled fronts against
        # 72, landing evaluations 526 against 372 of 600, every front landing, median settled expected
        # utility 78.6 against 78.2 (higher on 13 of 20; level on 0-9, ahead on 13-22), the buffer's
        # commands delivered 1.00 at the median as before (docs/results.md, "A ladder of noise ratios").
        "noise_ladder": 3.0,
        # Decayed within the budget, so the last episodes are 95% policy: at 600k, the cutoff the 100k-step
        # comparison ran with, no seed landed while training; at 300k every seed does.
        "exploration_cutoff": 300_000,
        "min_exploration_ratio": 0.05,
        "sample_by": "step",  # a 400-step landing weighs eight times a 50-step crash
        "front_fraction": 0.25,  # fit the front's episodes closely (tuned on seeds 10-12 at 100k steps)
        # A landing is one evaluation's outcome (a greedy front lands at 6-9% of evaluations, none before
        # 150k): evaluate every 10k steps, twice the snapshots of the network to find one in, and keep the
        # best. On 30 fresh seeds (13-42) 26 trained fronts land against 13 every 20k steps, for 11-12% of
        # the budget spent evaluating against 6% (docs/results.md, "Evaluating twice as often"). Asking 20
        # sampled commands at every evaluation instead (eval_command_samples), the same network asked more,
        # was level with the preset on held-out seeds: not adopted ("Asking more at every evaluation").
        "eval_every": 10_000,
        "eval_max_points": 20,
        "keep_best": True,
        # A categorical over 21 bins per engine, the executed and stored actions quantised to the bins:
        # every buffer episode is then one the greedy policy can repeat exactly, as with discrete actions,
        # and a landing in the buffer is repeated where the regression head's small errors crash.
        "action_head": "bins",
        "quantize_actions": True,
        "tanh_output": False,
        # The front's commands are exploring episodes' returns, which no greedy policy repeats in this
        # chaotic task (0.15-0.25 of them delivered at 300k steps): settle the run's front on what the
        # policy delivers, keeping every trade-off. Seeds 1-6: 0.90-1.00 delivered after 32 tries a
        # command, median 0.95, every landing kept (docs/results.md, "Settling the front").
        "settle_rounds": 32,
        # Asked as it is at nearby horizons first, a missed command is delivered as the buffer gave it more
        # often, landings included: seeds 13-17 (not tuned on) land on 4 fronts of 5 against 2, median
        # expected utility 75.8 against 25.0, every hypervolume at least as large ("Settling at nearby
        # horizons"; 20 was chosen on seeds 0-9, 40 after seeds 13-17 landed one more with it).
        "settle_horizons": 40,
    },
    "mo-mountaincarcontinuous-deterministic-v0": {
        "total_timesteps": 200_000,
        "learning_rate": 1e-3,  # grid: 0.01, 0.001, 0.004
        "batch_size": 256,  # grid: 256, 64
        "hidden_dim": 256,  # grid: 64, 256
        "max_buffer_size": 600,  # grid: 600, 6000
        "num_er_episodes": 20,  # grid: 20, 100
        "num_step_episodes": 10,  # grid: 10, 100
        # Episodes last up to 999 steps: 50 updates per 10 of them never fit the goal-reaching ones
        # (measured: 0 of 4 commands reached the goal at 100k steps; with 500 updates all did).
        "num_model_updates": 500,
        "max_return": [0.0, 0.0],
        "scaling_factor": [0.002, 0.01, 0.002],
        # Sparse reward: white noise averages out and never climbs the hill; coloured noise keeps
        # pushing one way long enough to build momentum (Eberhard et al., 2023).
        "noise_strategy": "pink",
        "random_episodes_noise": "pink",
        "noise_start": 0.8,
        "exploration_cutoff": 100_000,  # grid: 100000, 300000, 1000000
        "min_exploration_ratio": 0.1,
        "eval_every": 20_000,
        "eval_max_points": 20,
        # The velocity spans 0.14 of a unit: unnormalised, the sigmoid state embedding barely sees which
        # way the car moves and the policy pushes one way throughout (docs/results.md, "Command
        # fidelity"). Normalised by the warm-up episodes, and with a quarter of each batch from the
        # front's episodes, the front's fastest climb went from 368 steps to 72 (seed 0, 100k steps).
        "normalize_observations": True,
        "front_fraction": 0.25,
        # 2,000 steps on the front's own episodes before each evaluation: the median of seeds 1-5 delivers
        # 0.93 of its commands at 100k steps (0.73-1.00), against 0.73 without (0.00-0.90; docs/results.md,
        # "Polishing on the front").
        "polish_updates": 2000,
        # Fidelity along training still swings with one-step misses (0.73-1.00 at the last evaluation): keep the
        # evaluation that delivers the most of its commands among those within 1% of the best hypervolume
        # (docs/results.md, "Polishing on the front"), its rollouts charged to the budget.
        "keep_best": True,
        "keep_best_by": "fidelity",
        # What misses remain are a step late or a little fuel over: settling the front asks a nearby
        # command it delivers (seed 5 at 100k: 0.86 -> 1.00, hypervolume unchanged; "Settling the front").
        "settle_rounds": 32,
    },
}
# The stochastic originals train with the same settings as their deterministic variants, except that the
# mountain car keeps its last evaluation: with a random start an evaluation is one draw, and the best of
# several draws is an optimistic one. Neither settles its front: a settled command would be one lucky draw.
# For the same reason the stochastic lander evaluates every 20k steps, not twice as often: more one-draw
# evaluations to keep the best of would pick a luckier draw, not a better policy. It explores with the mix
# drawing afresh every step, as before: the held draw's gain on the deterministic lander is the network
# repeating a landing episode exactly, which a random start does not allow, and here (seeds 0-4 at 300k)
# neither lands (docs/results.md, "The stochastic lander"), nor with the feedback policies (0 of 310
# episodes asked again land).
PRESETS["mo-lunar-lander-continuous-v3"] = {
    **{
        name: value
        for name, value in PRESETS["mo-lunar-lander-continuous-deterministic-v0"].items()
        # the command features and polishing recall episodes from one start state, which a random start
        # does not have, and the noise ladder was chosen with them (none measured on this variant)
        if name
        not in (
            "settle_rounds",
            "settle_horizons",
            "noise_hold",
            "feedback_gain",
            "command_features",
            "command_feature_scale",
            "polish_updates",
            "noise_ladder",
        )
    },
    "noise_strategy": "mix",
    "eval_every": 20_000,
}
PRESETS["mo-mountaincarcontinuous-v0"] = {
    name: value
    for name, value in PRESETS["mo-mountaincarcontinuous-deterministic-v0"].items()
    if name not in ("keep_best", "keep_best_by", "settle_rounds")
}

# The original PCN's benchmarks (discrete actions), with mo-gymnasium's true fronts (agent.envs.known_front).
PRESETS["deep-sea-treasure-v0"] = {
    "total_timesteps": 30_000,  # learns the whole true front in about 25 s here
    "max_return": [24.0, -1.0],  # the best treasure is 23.7; every step costs 1
    "scaling_factor": [0.1, 0.1, 0.01],  # treasures up to 23.7, times and horizons up to 100
    "eval_every": 5_000,
}
PRESETS["minecart-v0"] = {
    "total_timesteps": 200_000,
    "max_return": [1.5, 1.5, 0.0],  # a cart holds 1.5 of ore; fuel is only spent
    # morl-baselines' Minecart example's factors for the ore and fuel; horizons reach 1,000 steps,
    # so 0.01 keeps the scaled horizon near 1 where its 0.1 would saturate the sigmoid embedding.
    "scaling_factor": [1.0, 1.0, 0.1, 0.01],
    "max_buffer_size": 200,
    "eval_every": 20_000,
}
PRESETS["minecart-deterministic-v0"] = PRESETS["minecart-v0"]

# mo-gymnasium's MuJoCo tasks (the `mujoco` extra), 1,000-step limit, action bounds [-1, 1]. Untuned:
# sizes as for the lander (long episodes), morl-baselines PCN's Gaussian noise of 0.1, and scaling that
# maps returns of a few hundred and horizons up to 1,000 near 1.
_MUJOCO_PRESET: dict[str, Any] = {
    "total_timesteps": 200_000,
    "hidden_dim": 256,
    "num_er_episodes": 20,
    "num_step_episodes": 10,
    "num_model_updates": 100,
    "max_buffer_size": 600,
    "noise_strategy": "gaussian",
    "noise_start": 0.1,
    "sample_by": "step",  # a 1,000-step run weighs more than a 20-step fall
    "eval_every": 20_000,
    "eval_max_points": 20,
}
PRESETS["mo-hopper-v5"] = {
    **_MUJOCO_PRESET,
    # forward velocity, jump height and control cost, each with hopper's +1 a step for staying up
    "max_return": [4000.0, 2000.0, 1000.0],
    "scaling_factor": [0.01, 0.01, 0.01, 0.001],
}
PRESETS["mo-halfcheetah-v5"] = {
    **_MUJOCO_PRESET,
    "max_return": [10000.0, 0.0],  # forward velocity; control cost is never positive
    "scaling_factor": [0.01, 0.001, 0.001],
}
PRESETS["mo-swimmer-v5"] = {
    **_MUJOCO_PRESET,
    "max_return": [1000.0, 0.0],
    "scaling_factor": [0.05, 0.01, 0.001],
}


def preset_config(env_id: str, **overrides: Any) -> PCNConfig:
    """The preset for `env_id` (defaults where there is none), with `overrides` applied on top.

    A preset's `noise_hold` belongs to its strategy: overriding `noise_strategy` with another one (and
    not `noise_hold` too) starts that strategy without the hold (a fresh draw every step)."""
    values: dict[str, Any] = {"env_id": env_id, **PRESETS.get(env_id, {})}
    given = {k: v for k, v in overrides.items() if v is not None}
    changed = "noise_strategy" in given and given["noise_strategy"] != values.get(
        "noise_strategy", PCNConfig.noise_strategy
    )
    if changed and "noise_hold" not in given:
        values.pop("noise_hold", None)
    values.update(given)
    config = PCNConfig.from_dict(values)
    config.validate()
    return config
