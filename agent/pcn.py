"""The PCN training loop for continuous (and discrete) actions.

Read top to bottom: random episodes fill the buffer; then each iteration updates the model on
(episode, timestep) pairs from the buffer, chooses one command per environment, and collects one
episode per environment in lock-step, with a single batched forward pass per step (each environment
conditioned on its own command). Every `eval_every` steps the greedy policy is rolled out on each
non-dominated command of the buffer; the achieved returns form the learned front.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import agent.envs as envs
from agent import checkpoint as ckpt
from agent.buffer import Batch, EpisodeBuffer, crowding_distance, non_dominated_mask
from agent.callbacks import Callback
from agent.commands import advance_command, choose_commands, sample_evaluation_commands
from agent.config import PCNConfig
from agent.evaluation import Scorer, Trajectory, evaluate_commands, point_dicts, settle_commands
from agent.exploration import Exploration, noise_ratio
from agent.metrics import hypervolume, pareto_front
from agent.model import ModelSpec, PCNModel, Policy
from agent.objectives import objective_names
from agent.optim import FusedAdam, scheduled_learning_rate

logger = logging.getLogger(__name__)

DEFAULT_ACTION_BINS = 21
"""Bins per action dimension of the bins head when the config leaves it at 0: an odd count, so the
middle of the range (and both bounds) is a bin of its own."""
DEFAULT_ACTION_COMPONENTS = 5
"""Gaussian components of the mixture head when the config leaves it at 0."""


@dataclass
class _Snapshot:
    """One evaluation kept by `keep_best`: the acting weights, the commands asked and the front."""

    step: int
    weights: dict[str, torch.Tensor]
    commands: list[tuple[np.ndarray, float]]
    metrics: dict[str, float]
    points: list[dict[str, Any]]


KEEP_BY_FIDELITY_MARGIN = 0.01
"""keep_best_by "fidelity" chooses among the evaluations within this share of the best hypervolume."""


def choose_kept(snapshots: list[_Snapshot]) -> _Snapshot:
    """The evaluation keep_best_by "fidelity" keeps: among those within 1% of the best hypervolume,
    the one delivering the largest share of its commands; ties go to the higher hypervolume, then
    to the later evaluation."""
    best = max(s.metrics["hypervolume"] for s in snapshots)
    eligible = [s for s in snapshots if s.metrics["hypervolume"] >= (1.0 - KEEP_BY_FIDELITY_MARGIN) * best]

    def key(s: _Snapshot) -> tuple[float, float, int]:
        delivered = s.metrics.get("fidelity", math.nan)
        return (delivered if math.isfinite(delivered) else -1.0, s.metrics["hypervolume"], s.step)

    return max(eligible, key=key)


def next_evaluation(due: float, every: int, late_every: int = 0, late_from: float = math.inf) -> float:
    """The environment step at which the evaluation after the one due at `due` falls due (`due` 0:
    the first one; `math.inf`: none). Evaluations come every `every` steps (0: none) and, when
    `late_every` is set, every `late_every` steps from step `late_from` on, the first of them at
    `late_from` itself. Like the training loop, the steps count from the due step, not from the
    step at which the evaluation ran, so a late evaluation does not shift the ones after it."""
    if late_every > 0 and due >= late_from:
        return due + late_every
    step = due + every if every > 0 else math.inf
    return min(step, late_from) if late_every > 0 else step


@dataclass
class TrainResult:
    steps: int
    wall_time: float
    status: str
    metrics: dict[str, float]
    front_points: list[dict[str, Any]] = field(default_factory=list)


def make_env(env_id: str, env_kwargs: dict[str, Any] | None = None, render_mode: str | None = None) -> gym.Env:
    """A Gymnasium environment by id: this project's, mo-gymnasium's or Gymnasium's own (no `module:` ids)."""
    envs.require_registered_env_id(env_id)  # registers mo-gymnasium's ids; one line naming close matches
    kwargs = dict(env_kwargs or {})
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    return gym.make(env_id, disable_env_checker=True, **kwargs)


def finite_bounds(space: gym.spaces.Space) -> tuple[np.ndarray | None, np.ndarray | None]:
    if isinstance(space, gym.spaces.Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
        return space.low.astype(np.float32), space.high.astype(np.float32)
    return None, None


class PCNTrainer:
    """Trains one PCN model; `train()` runs the loop, `save()` writes a checkpoint folder."""

    def __init__(self, config: PCNConfig, callbacks: list[Callback] | None = None, command: str = "") -> None:
        config.validate()
        self.config = config
        self.callbacks = list(callbacks or [])
        self.command = command
        self.stop_requested = False
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        # Evaluation seeds come from a child of the one generator, so evaluating more or less often
        # does not change what training sees.
        self.eval_rng = self.rng.spawn(1)[0]
        # Polishing a copy draws its batches from a generator of its own, so training's draws are the
        # unpolished run's; polishing the training network draws from training's, as it always did.
        self.polish_rng = self.rng.spawn(1)[0] if config.polish_copy else self.rng
        # the training network's tensors (`_trained_tensors`) before a polished copy was evaluated
        self._unpolished: list[list[torch.Tensor]] | None = None

        self.num_envs = config.num_step_episodes
        self.envs = [make_env(config.env_id, config.env_kwargs) for _ in range(self.num_envs)]
        self.eval_env = make_env(config.env_id, config.env_kwargs)
        env = self.envs[0]
        self.reward_dim = int(env.unwrapped.reward_space.shape[0])  # type: ignore[attr-defined]
        obs_space, action_space = env.observation_space, env.action_space
        if not isinstance(obs_space, gym.spaces.Box):
            raise TypeError(f"PCN needs a Box observation space, {config.env_id} has {obs_space}")
        self.continuous = isinstance(action_space, gym.spaces.Box)
        if not self.continuous and not isinstance(action_space, gym.spaces.Discrete):
            raise TypeError(f"unsupported action space {action_space}")
        self.obs_dim = math.prod(obs_space.shape)
        if isinstance(action_space, gym.spaces.Box):
            self.action_dim = math.prod(action_space.shape)
        else:
            self.action_dim = int(action_space.n)  # type: ignore[attr-defined]
        self.action_low, self.action_high = finite_bounds(action_space)
        bins = config.action_head == "bins"
        if config.quantize_actions and not bins:
            raise ValueError("quantize_actions needs the bins head (action_head='bins')")
        if bins and (not self.continuous or self.action_low is None):
            raise ValueError(
                f"the bins head needs a Box action space with finite bounds; {config.env_id} has {action_space}"
            )
        tanh_output = config.tanh_output
        if tanh_output is None:
            tanh_output = self.continuous and self.action_low is not None and config.action_head == "mse"
        if tanh_output and self.action_low is None:
            raise ValueError("tanh_output needs finite action bounds")

        d = self.reward_dim
        # Unset values come from the environment: documented, else derived from its reward space.
        defaults = envs.return_defaults(config.env_id, env)
        chosen = {}
        for name in ("max_return", "scaling_factor", "ref_point"):
            value = getattr(config, name)
            value = getattr(defaults, name) if value is None else value
            if value is None:
                raise ValueError(envs.missing_value_message(config.env_id, name))
            chosen[name] = value
        self.max_return = np.asarray(chosen["max_return"], dtype=np.float32)
        scaling = np.asarray(chosen["scaling_factor"], dtype=np.float32)
        self.ref_point = np.asarray(chosen["ref_point"], dtype=np.float64)
        for name, values, size in (
            ("max_return", self.max_return, d),
            ("scaling_factor", scaling, d + 1),
            ("ref_point", self.ref_point, d),
        ):
            if values.shape != (size,):
                raise ValueError(f"{name} needs {size} values for {config.env_id}, got {values.size}")
        self.scorer = Scorer(self.ref_point, config.num_eval_weights, envs.known_front(config.env_id))

        spec = ModelSpec(
            self.obs_dim,
            self.action_dim,
            d,
            config.hidden_dim,
            self.continuous,
            bool(tanh_output),
            action_head=config.action_head if self.continuous else "mse",
            action_bins=(config.action_bins or DEFAULT_ACTION_BINS) if bins else 0,
            action_components=(config.action_components or DEFAULT_ACTION_COMPONENTS)
            if self.continuous and config.action_head == "mixture"
            else 0,
            normalize_observations=config.normalize_observations,
            quantized=bins and config.quantize_actions,
            command_features=config.command_features,
            command_feature_scale=config.command_feature_scale if config.command_features else 0.0,
        )
        self.model = PCNModel(spec, scaling, self.action_low, self.action_high, feature_seed=config.seed)
        # torch's fused Adam kernel, called directly (agent/optim.py): the same steps as
        # torch.optim.Adam(fused=True), without its 1.4 s import of torch._dynamo or per-step hooks
        self.optimizer = FusedAdam(self.model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
        # With ema_decay > 0 an exponential moving average of the weights acts (collects, is evaluated
        # and is saved); the gradient steps update self.model and the average follows it.
        self.acting_model = self.model
        if config.ema_decay > 0.0:
            self.acting_model = copy.deepcopy(self.model).requires_grad_(False)
        self._ema_pairs: tuple[list[torch.Tensor], list[torch.Tensor]] = (
            list(self.acting_model.parameters()),
            list(self.model.parameters()),
        )
        self.policy = Policy(self.acting_model, self.max_return, self.action_low, self.action_high)
        self.buffer = EpisodeBuffer(config.max_buffer_size, config.gamma, config.crowding_threshold)

        episode_length = getattr(env.spec, "max_episode_steps", None) or 1000
        if self.continuous:
            low = self.action_low if self.action_low is not None else -np.ones(self.action_dim, np.float32)
            high = self.action_high if self.action_high is not None else np.ones(self.action_dim, np.float32)
            self.exploration: Exploration | None = Exploration(
                config.noise_strategy,
                low,
                high,
                self.rng,
                self.num_envs,
                episode_length,
                config.noise_beta,
                coloured_warmup=config.random_episodes_noise == "pink",
                hold=config.noise_hold,
                feedback_gain=config.feedback_gain,
                feedback_share=config.feedback_share,
            )
        else:
            self.exploration = None
        self.global_step = 0
        self.episodes_seen = 0
        self.last_eval: dict[str, float] = {}
        self.last_eval_step = -1
        self.last_points: list[dict[str, Any]] = []
        self.eval_steps = 0
        """Environment steps spent by evaluations (counted in global_step with keep_best)."""
        self.best: _Snapshot | None = None
        self.candidates: list[_Snapshot] = []
        """Every evaluation's snapshot, with keep_best_by "fidelity" (the choice needs the best
        hypervolume of the whole run)."""
        self.restored: _Snapshot | None = None
        self.settled: list[tuple[np.ndarray, float]] | None = None
        """The settled commands, once `settle_front` has run."""
        self.last_commands: list[tuple[np.ndarray, float]] = []
        """The commands of the last (or kept) evaluation, in the order of its first points."""
        self.start_time = time.perf_counter()

    # ------------------------------------------------------------------ collection
    def _reset(self, env: gym.Env) -> np.ndarray:
        observation, _ = env.reset(seed=int(self.rng.integers(2**31 - 1)))
        return np.asarray(observation, dtype=np.float32).ravel()

    def collect(self, count: int, commands: tuple[np.ndarray, np.ndarray] | None) -> list[np.ndarray]:
        """Run `count` (<= num_envs) episodes in lock-step and add them to the buffer.

        With `commands` None the actions are random (warm-up); otherwise environment i follows
        command i with exploration noise. Returns each episode's return.
        """
        envs_ = self.envs[:count]
        observations = np.stack([self._reset(env) for env in envs_])
        obs_log: list[list[np.ndarray]] = [[] for _ in range(count)]
        act_log: list[list[Any]] = [[] for _ in range(count)]
        rew_log: list[list[np.ndarray]] = [[] for _ in range(count)]
        if self.exploration is not None:
            # every episode of a collection starts and ends in it, so the hold changes between episodes
            until = self.config.noise_hold_until
            self.exploration.hold = 1 if 0 < until <= self.global_step else self.config.noise_hold
            for i in range(count):
                self.exploration.start_episode(i)
        conditioned = commands is not None
        if commands is not None:
            desired_return, desired_horizon = commands[0].copy(), commands[1].copy()
        else:  # unused by random actions, but keeps one code path
            desired_return = np.zeros((count, self.reward_dim), np.float32)
            desired_horizon = np.ones(count, np.float32)
        config = self.config
        ratio = self._episode_ratios(
            count,
            noise_ratio(self.global_step, config.noise_start, config.exploration_cutoff, config.min_exploration_ratio),
        )
        rewards = np.zeros((count, self.reward_dim), np.float32)
        active = np.arange(count)
        t = 0
        while active.size > 0:
            actions = self._actions(
                observations[active],
                active,
                t,
                conditioned,
                desired_return[active],
                desired_horizon[active],
                ratio if isinstance(ratio, float) else ratio[active],
            )
            # What the environment executes; the unclipped noisy action stays the target with
            # clip_targets off (it equals the executed one otherwise).
            if self.model.spec.quantized:  # executed and stored as bin values, so the greedy policy can repeat them
                actions = self.model.quantize(actions)
            executed = actions
            if self.continuous and self.action_low is not None and not config.clip_targets:
                executed = np.clip(actions, self.action_low, self.action_high)
            done = np.zeros(active.size, dtype=bool)
            for row, env_index in enumerate(active.tolist()):
                step = envs_[env_index].step(executed[row] if self.continuous else int(executed[row]))
                next_obs, reward, terminated, truncated, _ = step
                rewards[env_index] = reward
                obs_log[env_index].append(observations[env_index].copy())
                act_log[env_index].append(actions[row])
                rew_log[env_index].append(rewards[env_index].copy())
                done[row] = terminated or truncated
                observations[env_index] = np.asarray(next_obs, dtype=np.float32).ravel()
            if conditioned:
                desired_return[active], desired_horizon[active] = advance_command(
                    desired_return[active], desired_horizon[active], rewards[active], self.max_return
                )
            self.global_step += active.size
            active = active[~done]
            t += 1

        episode_returns = []
        for i in range(count):
            actions_array = np.asarray(act_log[i], dtype=np.float32 if self.continuous else np.int64)
            episode = self.buffer.add(np.stack(obs_log[i]), actions_array, np.stack(rew_log[i]), self.global_step)
            episode_returns.append(episode.episode_return)
        self.episodes_seen += count
        self.buffer.prune()
        return episode_returns

    def _episode_ratios(self, count: int, ratio: float) -> float | np.ndarray:
        """The noise ratio of each of `count` episodes: `ratio` for all (a float) without a ladder;
        with `noise_ladder` L > 1, one per environment, the noisy ones (after the `greedy_episodes`)
        from `ratio` down to `ratio / L` geometrically."""
        ladder = self.config.noise_ladder
        if ladder == 1.0:
            return ratio
        ratios = np.full(count, ratio, np.float32)
        first = min(self.config.greedy_episodes, count)
        noisy = count - first
        if noisy > 1:
            ratios[first:] = ratio * ladder ** (-np.arange(noisy) / (noisy - 1))
        return ratios

    def _actions(
        self,
        observations: np.ndarray,
        env_indices: np.ndarray,
        t: int,
        conditioned: bool,
        desired_return: np.ndarray | None,
        desired_horizon: np.ndarray | None,
        ratio: float | np.ndarray,
    ) -> np.ndarray:
        timesteps = np.full(env_indices.size, t)
        if not conditioned:
            if self.exploration is not None:
                return self.exploration.random_actions(self.config.random_episodes_noise, env_indices, timesteps)
            return self.rng.integers(0, self.action_dim, size=env_indices.size)
        with torch.inference_mode():
            out = self.acting_model(
                torch.from_numpy(observations),
                torch.from_numpy(desired_return),
                torch.from_numpy(desired_horizon).reshape(-1, 1),
            )
            out = (self.acting_model.greedy(out) if self.continuous else out).numpy()
        # The first `greedy_episodes` environments act greedily, as evaluation does (noise is drawn
        # for every row and discarded for those).
        greedy = env_indices < self.config.greedy_episodes
        if self.exploration is not None:
            noisy = self.exploration.perturb(
                out, ratio, env_indices, timesteps, clip=self.config.clip_targets, observations=observations
            )
            if greedy.any():
                plain = out[greedy]
                if self.config.clip_targets and self.action_low is not None:
                    plain = np.clip(plain, self.action_low, self.action_high)
                noisy[greedy] = plain
            return noisy
        # Discrete: sample from the softmax, as in the original PCN.
        logits = out - out.max(axis=1, keepdims=True)
        probs = np.exp(logits)
        probs /= probs.sum(axis=1, keepdims=True)
        u = self.rng.random((probs.shape[0], 1))
        sampled = np.minimum((probs.cumsum(axis=1) < u).sum(axis=1), self.action_dim - 1)
        return np.where(greedy, out.argmax(axis=1), sampled)

    # ------------------------------------------------------------------ learning
    def update(self, polish: bool = False) -> float:
        """One gradient step on a batch of (episode, timestep) pairs; returns the loss. With `polish`,
        the batch comes from the non-dominated episodes alone (`polish_batch`)."""
        config = self.config
        if polish:
            batch = self.polish_batch()
        else:
            batch = self.buffer.sample(
                config.batch_size, self.rng, by_step=config.sample_by == "step", front_fraction=config.front_fraction
            )
        prediction = self.model(
            torch.from_numpy(batch.observations),
            torch.from_numpy(batch.desired_returns),
            torch.from_numpy(batch.desired_horizons).reshape(-1, 1),
        )
        loss = self.model.loss(prediction, torch.from_numpy(batch.actions))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.acting_model is not self.model:
            with torch.no_grad():
                torch._foreach_lerp_(self._ema_pairs[0], self._ema_pairs[1], 1.0 - self.config.ema_decay)
        return float(loss.detach())

    def learning_rate(self) -> float:
        """The schedule's learning rate at the current environment step."""
        config = self.config
        return scheduled_learning_rate(
            config.learning_rate,
            self.global_step,
            config.total_timesteps,
            config.learning_rate_schedule,
            config.learning_rate_decay_start,
            config.learning_rate_final,
        )

    def polish_batch(self) -> Batch:
        """A batch of the front's episodes alone, drawn as `polish_sample_by` says."""
        by_step = self.config.polish_sample_by == "step"
        return self.buffer.sample(self.config.batch_size, self.polish_rng, by_step=by_step, front_fraction=1.0)

    def _trained_tensors(self) -> list[list[torch.Tensor]]:
        """What gradient steps change, in place: each distinct network's state tensors (the training
        network, and the moving average if one acts), then the optimiser's moments and step counts."""
        models = {id(m): m for m in (self.model, self.acting_model)}.values()
        optimizer = self.optimizer
        return [list(m.state_dict().values()) for m in models] + [
            optimizer.exp_avgs,
            optimizer.exp_avg_sqs,
            optimizer.steps,
        ]

    def resume_training(self) -> None:
        """After an evaluation that polished a copy (`polish_copy`), put back the training network and
        optimiser state it started from; nothing otherwise."""
        saved, self._unpolished = self._unpolished, None
        if saved is None:
            return
        with torch.no_grad():
            for group, values in zip(self._trained_tensors(), saved, strict=True):
                torch._foreach_copy_(group, values)

    def next_commands(self) -> tuple[np.ndarray, np.ndarray]:
        """One command per environment, or one for all of them (the original PCN) if so configured."""
        config = self.config
        count = self.num_envs if config.command_per_episode else 1
        returns, horizons = choose_commands(
            self.buffer, count, config.num_er_episodes, self.rng, self.max_return, config.horizon_decrement
        )
        if count == 1:
            returns, horizons = np.repeat(returns, self.num_envs, axis=0), np.repeat(horizons, self.num_envs)
        return returns, horizons

    # ------------------------------------------------------------------ evaluation
    def evaluation_commands(self) -> list[tuple[np.ndarray, float]]:
        """The non-dominated returns of the buffer (with their horizons) as commands; the most spread
        out `eval_max_points` of them when there are more. After a `keep_best` run, the commands of
        the evaluation it kept; after `settle_rounds`, the settled ones."""
        if self.settled is not None:
            return [(c.copy(), h) for c, h in self.settled]
        if self.restored is not None:
            return [(c.copy(), h) for c, h in self.restored.commands]
        episodes = self.buffer.non_dominated()
        if len(episodes) > self.config.eval_max_points:
            spread = crowding_distance(np.stack([e.episode_return for e in episodes]))
            order = np.argsort(-spread, kind="stable")[: self.config.eval_max_points]
            episodes = [episodes[i] for i in sorted(order)]
        return [(e.episode_return.astype(np.float32), float(e.length)) for e in episodes]

    def sampled_commands(self, base: list[tuple[np.ndarray, float]] | None = None) -> list[tuple[np.ndarray, float]]:
        """`eval_command_samples` commands drawn by the training rule (one of the evaluation
        commands with one objective raised by up to a standard deviation, a shorter horizon) from
        the evaluation generator, so drawing them leaves training unchanged."""
        return sample_evaluation_commands(
            self.evaluation_commands() if base is None else base,
            self.config.eval_command_samples,
            self.eval_rng,
            self.max_return,
            self.config.horizon_decrement,
        )

    def _evaluation_seeds(self, count: int) -> list[list[int | None]]:
        """One fresh seed per rollout from the evaluation generator."""
        return [[int(self.eval_rng.integers(2**31 - 1))] for _ in range(count)]

    def evaluate(self) -> tuple[dict[str, float], list[dict[str, Any]]]:
        """Greedy rollouts of every evaluation command; the indicators of the achieved front.

        With `eval_command_samples`, sampled commands are rolled out too, and those whose achieved
        return is non-dominated among all achieved returns (and new) join the front.
        """
        commands = self.evaluation_commands()
        if self.config.polish_updates and self.restored is None:
            if self.config.polish_copy:
                self.resume_training()  # each evaluation polishes the training network's copy
                self._unpolished = [[t.detach().clone() for t in group] for group in self._trained_tensors()]
            for _ in range(self.config.polish_updates):
                self.update(polish=True)
        # The collection environments are idle between iterations: the rollouts run as many at a time
        # in lock-step (one forward pass per step), with the results of one after the other.
        recorded: list[Trajectory] | None = [] if self.config.eval_episodes_to_buffer else None
        points = evaluate_commands(
            self.policy, self.envs, commands, self._evaluation_seeds(len(commands)), trajectories=recorded
        )
        sampled_commands = self.sampled_commands(commands)
        sampled = evaluate_commands(
            self.policy,
            self.envs,
            sampled_commands,
            self._evaluation_seeds(len(sampled_commands)),
            trajectories=recorded,
        )
        spent = int(sum(p.length for p in points + sampled))
        if sampled:
            everything = np.array([p.achieved_return for p in points + sampled])
            keep = non_dominated_mask(everything)[len(points) :]
            seen = {tuple(p.achieved_return) for p in points}
            joined: list[tuple[np.ndarray, float]] = []
            for point, command, kept in zip(sampled, sampled_commands, keep, strict=True):
                if kept and tuple(point.achieved_return) not in seen:
                    seen.add(tuple(point.achieved_return))
                    points.append(point)
                    joined.append(command)
            # one command per point: a kept evaluation re-asks (pcn compare) and settles its sampled ones too
            commands = commands + joined
        metrics = self.scorer.score(points)
        point_list = point_dicts(points)
        self.last_eval, self.last_points, self.last_commands = metrics, point_list, commands
        self.eval_steps += spent
        if self.config.keep_best or recorded is not None:
            self.global_step += spent  # rollouts that choose the network or feed it are charged
        if recorded and self.restored is None:
            for trajectory in recorded:
                self.buffer.add(trajectory.observations, trajectory.actions, trajectory.rewards, self.global_step)
            self.buffer.prune()
        by_fidelity = self.config.keep_best_by == "fidelity"
        better = self.best is None or metrics["hypervolume"] >= self.best.metrics["hypervolume"]
        if self.config.keep_best and self.restored is None and (by_fidelity or better):
            # by hypervolume only a better evaluation is copied; by fidelity every one is a candidate
            weights = {k: v.detach().clone() for k, v in self.acting_model.state_dict().items()}
            snapshot = _Snapshot(self.global_step, weights, commands, metrics, point_list)
            if by_fidelity:
                self.candidates.append(snapshot)
                self.best = choose_kept(self.candidates)
            else:
                self.best = snapshot
        return metrics, point_list

    def restore_best(self) -> None:
        """Make the kept evaluation's weights, commands and front the trainer's (after keep_best)."""
        if self.best is None:
            return
        self.acting_model.load_state_dict(self.best.weights)
        self.last_eval, self.last_points, self.last_commands = self.best.metrics, self.best.points, self.best.commands
        self.restored = self.best
        logger.info(
            "keeping the evaluation at step %d (hypervolume %.4g) of %d",
            self.best.step,
            self.best.metrics["hypervolume"],
            self.global_step,
        )

    # ------------------------------------------------------------------ the loop
    def train(self) -> TrainResult:
        config = self.config
        status = "failed"
        for callback in self.callbacks:
            callback.on_train_start(self.config)
        self.start_time = time.perf_counter()
        try:
            for start in range(0, config.num_er_episodes, self.num_envs):
                self.collect(min(self.num_envs, config.num_er_episodes - start), commands=None)
            if config.normalize_observations:
                self._fix_observation_statistics()
            if config.command_features:
                self._fix_command_statistics()
            late_from = config.eval_late_start * config.total_timesteps
            schedule = (config.eval_every, config.eval_every_late, late_from)
            next_eval = next_evaluation(0, *schedule)
            while self.global_step < config.total_timesteps and not self.stop_requested:
                iteration_start = time.perf_counter()
                steps_before = self.global_step
                self.resume_training()  # the polished copy was evaluated; training goes on from its own weights
                self.optimizer.lr = self.learning_rate()
                losses = [self.update() for _ in range(config.num_model_updates)]
                commands = self.next_commands()
                returns = self.collect(self.num_envs, commands)
                elapsed = time.perf_counter() - iteration_start
                metrics = self._iteration_metrics(losses, commands, returns, steps_before, elapsed)
                for callback in self.callbacks:
                    callback.on_iteration(self.global_step, metrics)
                if self.global_step >= next_eval:
                    self._evaluate_and_report()
                    next_eval = next_evaluation(next_eval, *schedule)
            status = "stopped" if self.stop_requested else "finished"
            if self.last_eval_step != self.global_step:  # the last iteration may have just evaluated
                self._evaluate_and_report()
            if self.config.keep_best:
                self.restore_best()
            if self.config.settle_rounds:
                self.settle_front()
        finally:
            wall = time.perf_counter() - self.start_time
            for callback in self.callbacks:
                callback.on_train_end(self.global_step, status, None if self.restored is None else self.restored.step)
        return TrainResult(self.global_step, wall, status, self.last_eval, self.last_points)

    def settle_front(self) -> int:
        """Settle the run's front (the last or the kept evaluation's) on what the policy delivers
        (`agent.evaluation.settle_commands`: `settle_horizons` nearby horizons, then `settle_rounds`
        lowering tries per missed command). Its commands
        and points become the run's, and so the saved checkpoint's; its metrics gain
        `buffer_fidelity` and `buffer_mean_shortfall`, the evaluated commands' own. The tries neither
        train nor choose the network, so like `pcn eval` they are not charged to the budget; the
        environment steps they took are returned and logged."""
        if not self.last_points:
            self.evaluate()
        # one command per point: `evaluate` keeps the commands of the sampled points that joined
        points = [ckpt.FrontPoint.model_validate(p) for p in self.last_points]
        commands, settled, spent = settle_commands(
            self.policy,
            self.envs,
            self.last_commands,
            points,
            self._evaluation_seeds,
            self.config.settle_rounds,
            ref_point=self.scorer.ref_point,
            horizons=self.config.settle_horizons,
        )
        # the evaluated front's own shares (its sampled commands' points included, as in its fidelity)
        before = {name: self.last_eval.get(name, math.nan) for name in ("fidelity", "mean_shortfall")}
        metrics = self.scorer.score(settled)
        metrics.update({f"buffer_{name}": value for name, value in before.items()})
        self.settled, self.last_commands = commands, commands
        self.last_eval, self.last_points = metrics, point_dicts(settled)
        for callback in self.callbacks:
            callback.on_settled(self.global_step, metrics, self.last_points)
        logger.info(
            "settled the front in %d environment steps: fidelity %.2f (the buffer's commands: %.2f), hypervolume %.4g",
            spent,
            metrics["fidelity"],
            before["fidelity"],
            metrics["hypervolume"],
        )
        return spent

    def _fix_observation_statistics(self) -> None:
        """Normalise observations by the warm-up episodes' statistics, in both networks."""
        observations = self.buffer.steps()[0]
        self.model.set_observation_statistics(observations)
        if self.acting_model is not self.model:
            self.acting_model.set_observation_statistics(observations)

    def _fix_command_statistics(self) -> None:
        """Standardise the command features' input by the warm-up episodes' commands (every step's
        return-to-go and horizon, as training feeds them), in both networks."""
        _, _, returns, horizons = self.buffer.steps()
        for model in {id(m): m for m in (self.model, self.acting_model)}.values():
            model.set_command_statistics(returns, horizons)

    def _evaluate_and_report(self) -> None:
        metrics, points = self.evaluate()
        self.last_eval_step = self.global_step  # after evaluate, which may count its steps (keep_best)
        logger.info("step %d: %s", self.global_step, {k: round(v, 3) for k, v in metrics.items()})
        meta = self.checkpoint_meta()
        for callback in self.callbacks:  # first: a front the store shows has its network kept already
            callback.on_evaluated_network(self.global_step, self.acting_model, meta, points)
        for callback in self.callbacks:
            callback.on_evaluation(self.global_step, metrics, points)

    def _iteration_metrics(
        self,
        losses: list[float],
        commands: tuple[np.ndarray, np.ndarray],
        returns: list[np.ndarray],
        steps_before: int,
        elapsed: float,
    ) -> dict[str, float]:
        nd_returns = pareto_front(self.buffer.returns())
        metrics = {
            "loss": float(np.mean(losses)) if losses else math.nan,
            "learning_rate": float(self.optimizer.lr),
            "steps_per_second": (self.global_step - steps_before) / max(elapsed, 1e-9),
            "noise_ratio": noise_ratio(
                self.global_step,
                self.config.noise_start,
                self.config.exploration_cutoff,
                self.config.min_exploration_ratio,
            ),
            "episodes": float(self.episodes_seen),
            "buffer_hypervolume": hypervolume(nd_returns, self.ref_point),
            "buffer_front_size": float(len(nd_returns)),
            "desired_horizon": float(np.mean(commands[1])),
        }
        mean_return = np.mean(returns, axis=0)
        for k in range(self.reward_dim):
            metrics[f"return_{k}"] = float(mean_return[k])
        return metrics

    # ------------------------------------------------------------------ saving
    def save(self, path: str | Path, wall_time: float | None = None) -> Path:
        """Write a checkpoint folder with the last evaluation's front (evaluating first if none)."""
        if not self.last_points:
            self.evaluate()
        return ckpt.save_checkpoint(path, self.acting_model, self.checkpoint_meta(wall_time), self.last_points)

    def checkpoint_meta(self, wall_time: float | None = None) -> dict[str, Any]:
        """The checkpoint metadata of the acting network as of now (with the last evaluation's metrics)."""
        env = self.envs[0]
        return {
            "env": {"id": self.config.env_id, "kwargs": self.config.env_kwargs},
            "spaces": ckpt.describe_spaces(env, objective_names(self.config.env_id, self.reward_dim)),
            "scaling_factor": [float(x) for x in self.model.scaling_factor.tolist()],
            "max_return": [float(x) for x in self.max_return],
            "ref_point": [float(x) for x in self.ref_point],
            "config": self.config.to_dict(),
            "steps": int(self.global_step),
            "seed": int(self.config.seed),
            "wall_time": float(wall_time if wall_time is not None else time.perf_counter() - self.start_time),
            "command": self.command,
            "metrics": {k: (float(v) if math.isfinite(v) else None) for k, v in self.last_eval.items()},
        }

    def close(self) -> None:
        for env in [*self.envs, self.eval_env]:
            env.close()
