"""The training loop: lock-step collection, learning on a fixed buffer, determinism, and a real
short ccdst-v0 run whose front is measured against the true one."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.callbacks import Callback
from agent.checkpoint import load_checkpoint
from agent.config import PCNConfig, preset_config
from agent.envs import CCDST_TRUE_HYPERVOLUME
from agent.exploration import Exploration
from agent.pcn import PCNTrainer


def tiny_trainer(steps: int = 300, seed: int = 0, **overrides: object) -> PCNTrainer:
    """A CCDST trainer with the regression head: these tests' figures were measured with it (the
    preset's quantised bins head is tested in test_action_heads.py)."""
    head = {"action_head": "mse", "quantize_actions": False}
    return PCNTrainer(
        preset_config("ccdst-v0", **{"total_timesteps": steps, "seed": seed, "eval_every": 0, **head, **overrides})
    )


def test_collection_is_lock_step_one_forward_pass_per_step() -> None:
    trainer = tiny_trainer()
    trainer.collect(trainer.num_envs, commands=None)  # fill the buffer
    calls: list[int] = []
    trainer.acting_model.register_forward_hook(lambda module, inputs, output: calls.append(inputs[0].shape[0]))
    commands = (
        np.tile([[-3.0, 5.0]], (trainer.num_envs, 1)).astype(np.float32),
        np.full(trainer.num_envs, 3.0, np.float32),
    )
    steps_before = trainer.global_step
    returns = trainer.collect(trainer.num_envs, commands)
    env_steps = trainer.global_step - steps_before
    assert len(returns) == trainer.num_envs == 10
    # CCDST episodes last at most 6 steps: at most 6 batched calls for all 10 environments
    assert len(calls) <= 6 and sum(calls) == env_steps
    assert calls[0] == trainer.num_envs
    trainer.close()


def test_updates_lower_the_loss_on_a_fixed_buffer() -> None:
    trainer = tiny_trainer()
    trainer.collect(trainer.num_envs, commands=None)
    trainer.collect(trainer.num_envs, commands=None)
    trainer.buffer.prune = lambda: None  # type: ignore[method-assign]
    first = np.mean([trainer.update() for _ in range(5)])
    for _ in range(300):
        trainer.update()
    last = np.mean([trainer.update() for _ in range(5)])
    # uniform random actions leave an irreducible part (1/12 for a uniform [0, 1] action)
    assert last < 0.7 * first
    trainer.close()


def _front_error(trainer: PCNTrainer) -> float:
    """Mean squared error of the network on the non-dominated episodes' own (state, command) pairs."""
    episodes = trainer.buffer.non_dominated()
    observations = np.concatenate([e.observations for e in episodes])
    returns = np.concatenate([e.returns_to_go for e in episodes])
    horizons = np.concatenate([np.arange(e.length, 0, -1, dtype=np.float32) for e in episodes])
    actions = np.concatenate([e.actions for e in episodes]).reshape(-1, 1)
    with torch.no_grad():
        predicted = trainer.model(
            torch.from_numpy(observations), torch.from_numpy(returns), torch.from_numpy(horizons).reshape(-1, 1)
        ).numpy()
    return float(np.mean((predicted - actions) ** 2))


def fixed_random_buffer_trainer(updates: int, **overrides: object) -> PCNTrainer:
    """A tiny CCDST trainer holding 40 random episodes (5 of them non-dominated) that are never pruned,
    after `updates` gradient steps on them; the same seed gives the same buffer and initial weights
    whatever the overrides."""
    trainer = tiny_trainer(**overrides)
    for _ in range(4):
        trainer.collect(trainer.num_envs, commands=None)
    trainer.buffer.prune = lambda: None  # type: ignore[method-assign]
    assert len(trainer.buffer.non_dominated()) == 5 and len(trainer.buffer) == 40
    for _ in range(updates):
        trainer.update()
    return trainer


def test_front_fraction_fits_the_front_episodes_closer() -> None:
    # the same seed, so the same random buffer and initial weights; only the batches differ
    errors = {}
    for fraction in (0.0, 1.0):
        trainer = fixed_random_buffer_trainer(300, front_fraction=fraction)
        errors[fraction] = _front_error(trainer)
        trainer.close()
    # measured: 0.0549 from the whole buffer, 0.0053 from the front alone (a tenth)
    assert errors[1.0] < 0.25 * errors[0.0]


def test_polishing_fits_the_front_before_each_evaluation_and_delivers_more_of_it() -> None:
    # the same seed, buffer and first updates; one trainer polishes on the front before evaluating
    results = {}
    for polish in (0, 400):
        trainer = fixed_random_buffer_trainer(100, polish_updates=polish)
        before = _front_error(trainer)
        metrics, _ = trainer.evaluate()
        results[polish] = (before, _front_error(trainer), metrics["fidelity"])
        trainer.close()
    (before0, after0, fidelity0), (before1, after1, fidelity1) = results[0], results[400]
    assert before0 == before1 and after0 == before0  # evaluating alone changes nothing
    # measured: the front's squared error 0.047 before, 0.006 polished; 2 of 5 commands delivered, then 3
    assert after1 < 0.2 * before1
    assert fidelity1 > fidelity0


def _weights(model: torch.nn.Module) -> list[torch.Tensor]:
    return [t.detach().clone() for t in model.state_dict().values()]


@pytest.mark.parametrize("ema_decay", [0.0, 0.75])
def test_polishing_a_copy_evaluates_it_and_puts_the_training_state_back(ema_decay: float) -> None:
    # the same seed, buffer and first updates; one trainer polishes a copy, the other does not polish
    plain = fixed_random_buffer_trainer(100, ema_decay=ema_decay)
    copied = fixed_random_buffer_trainer(100, ema_decay=ema_decay, polish_updates=400, polish_copy=True)
    before = _front_error(copied)
    networks = (copied.model, copied.acting_model)
    weights = [_weights(m) for m in networks]
    moments = [t.clone() for t in copied.optimizer.exp_avg_sqs + copied.optimizer.steps]
    plain_metrics, _ = plain.evaluate()
    metrics, _ = copied.evaluate()
    # the evaluated network is the polished one, as when the training network is polished
    assert _front_error(copied) < 0.2 * before
    assert not all(torch.equal(a, b) for a, b in zip(_weights(copied.acting_model), weights[1], strict=True))
    if not ema_decay:  # measured: 2 of 5 commands delivered, then 3 (a moving average follows more slowly)
        assert metrics["fidelity"] > plain_metrics["fidelity"]
    copied.resume_training()
    for network, saved in zip(networks, weights, strict=True):
        assert all(torch.equal(a, b) for a, b in zip(_weights(network), saved, strict=True))
    assert all(
        torch.equal(a, b) for a, b in zip(copied.optimizer.exp_avg_sqs + copied.optimizer.steps, moments, strict=True)
    )
    # and training goes on as the unpolished trainer's: the same batches, the same steps
    for _ in range(3):
        assert copied.update() == plain.update()
    assert all(
        torch.equal(a, b) for a, b in zip(_weights(copied.acting_model), _weights(plain.acting_model), strict=True)
    )
    plain.close()
    copied.close()


def test_a_run_polishing_a_copy_collects_what_the_unpolished_run_collects() -> None:
    # Three runs of one seed with an evaluation every 100 steps: without polishing, polishing the
    # training network, polishing a copy. The copy's run collects the unpolished run's episodes, step
    # for step; polishing the training network changes what is collected, so the comparison can fail.
    # Evaluations are not charged here (keep_best charges them, and the polished copy's rollouts have
    # other lengths, which move the noise schedule, as measured on the lander).
    runs = {}
    for name, fields in (
        ("plain", {}),
        ("training", {"polish_updates": 50}),
        ("copy", {"polish_updates": 50, "polish_copy": True}),
    ):
        trainer = tiny_trainer(600, eval_every=100, keep_best=False, **fields)
        trainer.train()
        episodes = [(e.episode_return.tolist(), e.actions.tolist()) for e in trainer.buffer.episodes]
        runs[name] = (trainer.episodes_seen, episodes, _weights(trainer.acting_model))
        trainer.close()
    assert runs["copy"][:2] == runs["plain"][:2]
    assert runs["training"][1] != runs["plain"][1]
    # the run ends on its last evaluation's network, polished, so the saved network is the evaluated one
    assert not all(torch.equal(a, b) for a, b in zip(runs["copy"][2], runs["plain"][2], strict=True))


def test_polishing_a_copy_needs_polishing() -> None:
    with pytest.raises(ValueError, match="polish_copy needs polish_updates"):
        PCNConfig(env_id="ccdst-v0", polish_copy=True).validate()


def test_polishing_draws_by_step_or_by_episode() -> None:
    # A batch's horizons are its steps' steps-to-go: L, L-1, ..., 1 over an episode of length L. By step a
    # long episode weighs by its length; by episode every front episode has the same share of the batch.
    means = {}
    for mode in ("step", "episode"):
        trainer = fixed_random_buffer_trainer(0, polish_sample_by=mode, batch_size=20_000)
        lengths = np.array([e.length for e in trainer.buffer.non_dominated()], dtype=np.float64)
        horizons = trainer.polish_batch().desired_horizons
        assert set(np.unique(horizons)) <= set(range(1, int(lengths.max()) + 1))
        means[mode] = horizons.mean()
        trainer.close()
    assert len(set(lengths)) > 1  # the front's episodes differ in length, so the two ways differ
    by_step = (lengths * (lengths + 1) / 2).sum() / lengths.sum()  # every step equally likely
    by_episode = ((lengths + 1) / 2).mean()  # every episode equally likely, then a step in it
    # 20,000 draws: the sample means sit within about 0.01 of their expectations, which lie 0.25 apart here
    assert abs(by_step - by_episode) > 0.2
    assert abs(means["step"] - by_step) < 0.05 and abs(means["episode"] - by_episode) < 0.05


def test_a_moving_average_of_the_weights_acts_and_is_saved(tmp_path: Path) -> None:
    trainer = tiny_trainer(ema_decay=0.75)
    trainer.collect(trainer.num_envs, commands=None)
    expected = [p.detach().clone() for p in trainer.model.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(trainer.acting_model.parameters(), expected, strict=True))
    for _ in range(3):
        trainer.update()
        expected = [
            0.75 * old + 0.25 * new.detach() for old, new in zip(expected, trainer.model.parameters(), strict=True)
        ]
    for average, want, new in zip(trainer.acting_model.parameters(), expected, trainer.model.parameters(), strict=True):
        assert torch.allclose(average, want, atol=1e-6)
        assert not torch.equal(average, new)  # the average lags the network
    assert trainer.policy.model is trainer.acting_model
    trainer.evaluate()
    loaded = load_checkpoint(trainer.save(tmp_path / "ckpt"))
    for saved, average in zip(loaded.policy.model.parameters(), trainer.acting_model.parameters(), strict=True):
        assert torch.equal(saved, average)
    trainer.close()


def test_sampled_evaluation_commands_only_add_new_non_dominated_points() -> None:
    plain, sampled = tiny_trainer(steps=600, seed=2), tiny_trainer(steps=600, seed=2, eval_command_samples=40)
    plain.train()
    sampled.train()
    # evaluation draws from its own generator: the extra commands leave training unchanged
    for a, b in zip(plain.model.parameters(), sampled.model.parameters(), strict=True):
        assert torch.equal(a, b)
    base, extended = plain.last_points, sampled.last_points
    assert extended[: len(base)] == base  # the buffer's commands first, evaluated as before
    extra = extended[len(base) :]
    assert len(extra) == 3  # measured: 40 samples at 600 steps add three points (HV 27.08 -> 27.27)
    commands = sampled.sampled_commands()
    assert len(commands) == 40 and all(h >= 1 for _, h in commands)
    assert all(np.all(r <= sampled.max_return) for r, _ in commands)
    achieved = np.array([p["achieved_return"] for p in extended])
    for point in extra:  # each extra point is new and not dominated by any achieved return
        mine = np.array(point["achieved_return"])
        assert sum(np.array_equal(mine, other) for other in achieved) == 1
        assert not any(np.all(other >= mine) and np.any(other > mine) for other in achieved)
    assert sampled.last_eval["hypervolume"] > plain.last_eval["hypervolume"]
    # one command per point, the joined samples' own: a kept evaluation re-asks and settles them too
    assert len(sampled.last_commands) == len(extended)
    for (command, horizon), point in zip(sampled.last_commands, extended, strict=True):
        assert np.allclose(command, point["desired_return"]) and horizon == pytest.approx(point["desired_horizon"])
    plain.close()
    sampled.close()
    settled = tiny_trainer(steps=600, seed=2, eval_command_samples=40, keep_best=True, settle_rounds=4)
    settled.train()
    asked = settled.evaluation_commands()
    assert len(asked) == len(settled.last_points) > len(base)
    for (command, horizon), point in zip(asked, settled.last_points, strict=True):
        assert np.allclose(command, point["desired_return"]) and horizon == pytest.approx(point["desired_horizon"])
    settled.close()


@pytest.mark.parametrize("clip_targets", [True, False])
def test_targets_are_the_executed_actions_or_the_noisy_ones_before_clipping(clip_targets: bool) -> None:
    import gymnasium as gym

    # noise of the whole action range around an action at the bound: most noisy actions leave [0, 1]
    trainer = tiny_trainer(noise_start=1.0, tanh_output=False, clip_targets=clip_targets)
    trainer.collect(trainer.num_envs, commands=None)
    executed: list[np.ndarray] = []
    for env in trainer.envs:  # what each environment is handed (CCDST would also clip by itself)
        env.step = lambda action, step=env.step: (executed.append(np.array(action)), step(action))[1]
    commands = (np.tile([[-1.0, 1.0]], (trainer.num_envs, 1)).astype(np.float32), np.ones(trainer.num_envs, np.float32))
    trainer.collect(trainer.num_envs, commands)
    episodes = trainer.buffer.episodes[-trainer.num_envs :]
    stored = np.concatenate([e.actions for e in episodes])
    outside = (stored < 0.0) | (stored > 1.0)
    assert outside.any() != clip_targets
    handed = np.concatenate(executed).reshape(stored.shape)
    assert handed.shape == stored.shape and handed.min() >= 0.0 and handed.max() <= 1.0
    assert np.array_equal(np.sort(handed.ravel()), np.sort(np.clip(stored, 0.0, 1.0).ravel()))
    # either way the environment executed the clipped action: replaying the clipped targets in a
    # fresh environment gives every stored episode's observations and return back
    env = gym.make("ccdst-v0")
    for episode in episodes:
        observation, _ = env.reset()
        total = np.zeros(2)
        for t, action in enumerate(episode.actions):
            assert np.array_equal(observation, episode.observations[t])
            observation, reward, *_ = env.step(np.clip(action, 0.0, 1.0))
            total += reward
        assert np.allclose(total, episode.episode_return)
    env.close()
    trainer.close()


def test_same_seed_gives_the_same_front() -> None:
    fronts = []
    for _ in range(2):
        trainer = tiny_trainer(steps=400, seed=3)
        fronts.append(trainer.train().front_points)
        trainer.close()
    assert fronts[0] == fronts[1] and len(fronts[0]) > 0
    other = tiny_trainer(steps=400, seed=4)
    assert other.train().front_points != fronts[0]
    other.close()


def test_training_uses_only_the_given_torch_threads() -> None:
    previous = torch.get_num_threads()
    try:
        for left_over, asked in ((3, 1), (1, 2)):  # whatever an earlier test or the machine left
            torch.set_num_threads(left_over)
            trainer = tiny_trainer(torch_threads=asked)
            assert torch.get_num_threads() == asked
            trainer.close()
    finally:
        torch.set_num_threads(previous)


@pytest.mark.slow
def test_short_ccdst_run_reaches_most_of_the_true_hypervolume() -> None:
    # Measured: seed 0, 1,500 steps reaches 0.970 of the true front's hypervolume (at (-7, 0));
    # seeds 1-4 at this budget reach 0.960, 0.955, 0.871 and 0.929, and 0.86-0.94 at 3,000 steps.
    trainer = tiny_trainer(steps=1_500, seed=0)
    result = trainer.train()
    trainer.close()
    assert result.metrics["hypervolume"] / CCDST_TRUE_HYPERVOLUME >= 0.93
    assert result.metrics["hypervolume_ratio"] == pytest.approx(result.metrics["hypervolume"] / CCDST_TRUE_HYPERVOLUME)
    # every evaluated point was a greedy rollout of a command taken from the buffer's front
    for point in result.front_points:
        assert point["desired_horizon"] in {1.0, 2.0, 3.0, 4.0, 5.0, 6.0}
        assert len(point["achieved_return"]) == 2


def test_next_evaluation_follows_the_early_then_the_late_cadence() -> None:
    from agent.pcn import next_evaluation

    assert next_evaluation(0, 10_000) == 10_000 and next_evaluation(30_000, 10_000) == 40_000
    assert next_evaluation(0, 0) == math.inf  # only at the end
    # every 10k until 150k, every 5k from 150k on; the first late one falls at 150k itself
    schedule = (10_000, 5_000, 150_000)
    dues = [next_evaluation(0, *schedule)]
    while dues[-1] < 170_000:
        dues.append(next_evaluation(dues[-1], *schedule))
    assert dues == [10_000 * k for k in range(1, 16)] + [155_000, 160_000, 165_000, 170_000]
    # a late start between two early ones is due itself
    assert next_evaluation(140_000, 10_000, 2_500, 145_000) == 145_000
    assert next_evaluation(145_000, 10_000, 2_500, 145_000) == 147_500
    # late only: nothing before the late start
    assert next_evaluation(0, 0, 1_000, 5_000) == 5_000 and next_evaluation(5_000, 0, 1_000, 5_000) == 6_000
    # late from the start
    assert next_evaluation(0, 10_000, 3_000, 0.0) == 3_000


def test_training_evaluates_on_the_late_cadence_after_its_start() -> None:
    evaluated: list[int] = []
    iterations: list[int] = []

    class Record(Callback):
        def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
            iterations.append(step)

        def on_evaluation(self, step: int, metrics: dict, points: list) -> None:
            evaluated.append(iterations[-1])  # the step of the iteration it followed

    # keep_best (the preset's) charges evaluations to the budget; the iterations' steps include them
    config = {"eval_every": 300, "eval_every_late": 100, "eval_late_start": 0.6, "keep_best": True}
    trainer = tiny_trainer(1_500, seed=0, **config)
    trainer.callbacks.append(Record())
    trainer.train()
    # the loop evaluates after the first iteration that reaches each due step, due steps written out
    dues = iter([300, 600, 900, 1_000, 1_100, 1_200, 1_300, 1_400, 1_500, 1_600, 1_700])
    expected, due = [], next(dues)
    for step in iterations:
        if step >= due:
            expected.append(step)
            due = next(dues)
    if expected[-1] != iterations[-1]:
        expected.append(iterations[-1])  # and once at the end
    assert evaluated == expected
    assert len(evaluated) >= 8  # 300, 600, then about every 100 steps from 900
    early = [s for s in evaluated if s < 900]
    assert len(early) == 2 and early[0] >= 300 and early[1] >= 600


def keep_best_config(**overrides: object) -> PCNConfig:
    """The keep_best tests' CCDST run: 1,500 steps of seed 1 evaluated every 150, with the regression
    head (their figures were measured with it)."""
    settings = {"total_timesteps": 1_500, "seed": 1, "eval_every": 150, "keep_best": True}
    return preset_config("ccdst-v0", **{**settings, "action_head": "mse", "quantize_actions": False, **overrides})


def test_keep_best_returns_the_best_evaluation_and_counts_its_steps(tmp_path: Path) -> None:
    from agent.callbacks import Callback
    from agent.compare import evaluate_pcn

    evaluations: list[tuple[float, list[dict]]] = []

    class Record(Callback):
        def on_evaluation(self, step: int, metrics: dict, points: list) -> None:
            evaluations.append((metrics["hypervolume"], points))

    from agent.callbacks import StoreCallback
    from agent.store import RunStore

    config = keep_best_config()
    store = RunStore(tmp_path / "store.sqlite")
    run_id = store.create_run("ccdst-v0", config.to_dict())
    trainer = PCNTrainer(config, [Record(), StoreCallback(store, run_id)])
    collected = [0]
    collect = trainer.collect

    def counting_collect(count: int, commands: object) -> list:
        before = trainer.global_step
        out = collect(count, commands)  # type: ignore[arg-type]
        collected[0] += trainer.global_step - before
        return out

    trainer.collect = counting_collect  # type: ignore[method-assign]
    result = trainer.train()
    hypervolumes = [hv for hv, _ in evaluations]
    # measured: seed 1 evaluates 10 times; the best (27.09, at 1,223 steps) is not the last (24.10),
    # so keeping the best is not keeping the last
    assert len(hypervolumes) >= 5 and max(hypervolumes) > hypervolumes[-1] + 1.0
    assert result.metrics["hypervolume"] == max(hypervolumes)
    best_points = next(points for hv, points in evaluations if hv == max(hypervolumes))
    assert result.front_points == best_points
    # the run store says which evaluation the run returned
    rows = [r for r in store.metrics(run_id) if r.name in ("eval/hypervolume", "eval/kept_step")]
    kept_step = next(r.value for r in rows if r.name == "eval/kept_step")
    assert kept_step == max(r.step for r in rows if r.name == "eval/hypervolume" and r.value == max(hypervolumes))
    # the evaluations' rollouts are charged to the budget
    spent = sum(int(p["length"]) for _, points in evaluations for p in points)
    assert trainer.eval_steps == spent > 0
    assert result.steps == trainer.global_step == collected[0] + spent
    # the kept weights and commands reproduce the kept front, in process and from the checkpoint
    again = evaluate_pcn(trainer.policy, trainer.eval_env, trainer.evaluation_commands())
    assert [p["achieved_return"] for p in again] == [p["achieved_return"] for p in best_points]
    checkpoint = load_checkpoint(trainer.save(tmp_path / "ck"))
    assert [p.achieved_return for p in checkpoint.front.points] == [p["achieved_return"] for p in best_points]
    first = best_points[0]
    replay = evaluate_pcn(
        checkpoint.policy,
        checkpoint.make_env(),
        [(np.asarray(first["desired_return"], np.float32), first["desired_horizon"])],
    )
    assert replay[0]["achieved_return"] == first["achieved_return"]
    trainer.close()


def test_without_keep_best_evaluations_do_not_spend_the_budget() -> None:
    runs = []
    for eval_every in (0, 150):
        trainer = PCNTrainer(
            preset_config("ccdst-v0", total_timesteps=600, seed=2, eval_every=eval_every, keep_best=False)
        )
        runs.append(trainer.train())
        trainer.close()
    assert runs[0].steps == runs[1].steps
    assert runs[0].front_points == runs[1].front_points


def test_discrete_environment_trains_with_cross_entropy() -> None:
    import mo_gymnasium  # noqa: F401  (registers deep-sea-treasure-v0)

    trainer = PCNTrainer(
        preset_config(
            "deep-sea-treasure-v0",
            total_timesteps=600,
            seed=0,
            eval_every=0,
            max_return=[124.0, 0.0],
            scaling_factor=[0.1, 0.1, 0.01],
            ref_point=[0.0, -50.0],
        )
    )
    assert not trainer.continuous and trainer.exploration is None
    result = trainer.train()
    assert result.steps >= 600 and result.metrics["hypervolume"] > 0
    actions = trainer.buffer.episodes[0].actions
    assert actions.dtype == np.int64
    trainer.close()


def test_one_command_per_episode_or_one_for_the_whole_iteration() -> None:
    for per_episode in (True, False):
        trainer = tiny_trainer(command_per_episode=per_episode)
        for _ in range(3):
            trainer.collect(trainer.num_envs, commands=None)
        returns, horizons = trainer.next_commands()
        assert returns.shape == (trainer.num_envs, 2) and horizons.shape == (trainer.num_envs,)
        distinct = len({tuple(r) for r in returns.tolist()})
        assert (distinct > 1) if per_episode else (distinct == 1 and len(set(horizons.tolist())) == 1)
        trainer.close()


def collected_and_greedy(**overrides: object) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A CCDST trainer under pure uniform noise (the mix at ratio 1) with `overrides`, warmed up and
    updated 30 times, collects one episode per environment on seeded commands; returns those episodes'
    returns and evaluation's greedy rollouts of the same commands (CCDST resets to the origin, so a
    greedy episode is a function of its command)."""
    from agent.evaluation import run_episode

    trainer = tiny_trainer(noise_strategy="mix", noise_start=1.0, exploration_cutoff=0, **overrides)
    trainer.collect(trainer.num_envs, commands=None)
    for _ in range(30):
        trainer.update()
    rng = np.random.default_rng(3)
    n = trainer.num_envs
    commands = (
        np.column_stack([-rng.integers(1, 6, n), rng.uniform(1, 6, n)]).astype(np.float32),
        rng.integers(1, 7, n).astype(np.float32),
    )
    returns = trainer.collect(n, commands)
    expected = [
        run_episode(trainer.policy, trainer.eval_env, commands[0][i], float(commands[1][i]))[0] for i in range(n)
    ]
    trainer.close()
    return [np.asarray(r) for r in returns], expected


def test_greedy_episodes_are_the_evaluation_rollouts_of_their_commands() -> None:
    """The first `greedy_episodes` environments collect exactly what evaluation would roll out for
    their commands (CCDST resets to the origin, so a greedy episode is a function of its command);
    the others, under pure uniform noise, do not."""
    returns, expected = collected_and_greedy(greedy_episodes=3)
    for i in range(3):
        np.testing.assert_allclose(returns[i], expected[i], atol=1e-5)
    assert sum(not np.allclose(returns[i], expected[i], atol=1e-3) for i in range(3, 10)) >= 5
    returns, expected = collected_and_greedy(greedy_episodes=0)
    assert sum(not np.allclose(returns[i], expected[i], atol=1e-3) for i in range(10)) >= 8


def test_noise_ladder_spreads_the_noisy_episodes_ratios_geometrically() -> None:
    """Ladder L over n noisy episodes: ratio * L^(-k / (n - 1)), after the greedy ones; 1 keeps the
    scalar ratio (so a run without a ladder draws and computes exactly as before)."""
    trainer = tiny_trainer(noise_ladder=16.0, greedy_episodes=2)  # ten environments, eight noisy
    ratios = trainer._episode_ratios(10, 0.8)
    np.testing.assert_allclose(ratios[2:], 0.8 * 16.0 ** (-np.arange(8) / 7), rtol=1e-6)
    assert ratios[2] == pytest.approx(0.8) and ratios[-1] == pytest.approx(0.05)
    trainer.close()
    trainer = tiny_trainer()
    assert trainer._episode_ratios(10, 0.8) == 0.8
    trainer.close()
    with pytest.raises(ValueError, match="noise_ladder"):
        preset_config("ccdst-v0", noise_ladder=0.5).validate()


def test_the_quietest_rung_of_a_steep_ladder_collects_its_commands_greedy_rollout() -> None:
    """Under pure uniform noise (mix, ratio 1) a ladder of 1e6 leaves the last environment a ratio
    of 1e-6: its episode is evaluation's rollout of its command, while the noisiest ones are not."""
    returns, expected = collected_and_greedy(noise_ladder=1e6)
    np.testing.assert_allclose(returns[-1], expected[-1], atol=1e-4)
    assert sum(not np.allclose(returns[i], expected[i], atol=1e-3) for i in range(4)) >= 3


def warmed_up_and_recording(
    trainer: PCNTrainer,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], tuple[np.ndarray, np.ndarray]]:
    """Warm `trainer` up (random episodes, five updates), then record the observations and actions of
    every episode its buffer is given from here on; returns the record and one command per
    environment for the next collection."""
    trainer.collect(trainer.num_envs, commands=None)
    for _ in range(5):
        trainer.update()
    episodes: list[tuple[np.ndarray, np.ndarray]] = []
    add = trainer.buffer.add

    def recording_add(observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray, step: int):  # type: ignore[no-untyped-def]
        episodes.append((np.asarray(observations), np.asarray(actions)))
        return add(observations, actions, rewards, step)

    trainer.buffer.add = recording_add  # type: ignore[method-assign]
    commands = (
        np.tile([[-3.0, 5.0]], (trainer.num_envs, 1)).astype(np.float32),
        np.full(trainer.num_envs, 6.0, np.float32),
    )
    return episodes, commands


def feedback_expected(exploration: Exploration, env_index: int, observations: np.ndarray) -> np.ndarray:
    """The actions environment `env_index`'s current feedback policy takes in `observations`, from its
    gain matrix as `feedback_policy` reports it."""
    gain = exploration.feedback_policy(env_index)
    assert gain is not None and gain.shape == (exploration.dims, observations.shape[1] + 1)
    features = np.concatenate([observations, np.ones((len(observations), 1), np.float32)], axis=1)
    return exploration.center + exploration.half_range * np.tanh(features @ gain.T)


def test_feedback_exploration_acts_on_the_environments_own_observations() -> None:
    """With the feedback strategy at ratio 1, every collected action is its episode's random feedback
    policy applied to the observation it was taken in: the trainer hands the exploration each row's
    raw observation, and each environment keeps one policy for its episode."""
    trainer = tiny_trainer(noise_strategy="feedback", noise_start=1.0, exploration_cutoff=0, feedback_gain=1.5)
    episodes, commands = warmed_up_and_recording(trainer)
    trainer.collect(trainer.num_envs, commands)
    exploration = trainer.exploration
    assert exploration is not None and len(episodes) == trainer.num_envs
    for i, (observations, actions) in enumerate(episodes):
        assert actions.shape[1] == exploration.dims
        np.testing.assert_allclose(actions, feedback_expected(exploration, i, observations), rtol=1e-5, atol=1e-6)
    # each environment drew its own policy
    assert len({exploration.feedback_policy(i).tobytes() for i in range(trainer.num_envs)}) == trainer.num_envs  # type: ignore[union-attr]
    trainer.close()


def test_noise_hold_until_ends_the_feedback_schedule_with_one_policy_an_episode() -> None:
    """Before `noise_hold_until` the feedback strategy draws a new policy every `noise_hold` steps, so
    an episode's last policy does not explain its first actions; from that step on each episode keeps
    one policy, which explains every action it took."""
    trainer = tiny_trainer(
        noise_strategy="feedback",
        noise_start=1.0,
        exploration_cutoff=0,
        feedback_gain=1.5,
        noise_hold=2,
        noise_hold_until=10**9,
    )
    episodes, commands = warmed_up_and_recording(trainer)
    exploration = trainer.exploration
    assert exploration is not None

    def explained(i: int) -> np.ndarray:
        observations, actions = episodes[i]
        expected = feedback_expected(exploration, i, observations)
        return np.isclose(actions, expected, rtol=1e-5, atol=1e-6).all(axis=1)

    trainer.collect(trainer.num_envs, commands)
    assert exploration.hold == 2
    long = [i for i in range(trainer.num_envs) if len(episodes[i][1]) >= 3]
    assert len(long) >= 3
    for i in long:
        steps = explained(i)
        last_draw = (len(steps) - 1) // 2 * 2  # the step the episode's last policy was drawn at
        assert steps[last_draw:].all() and not steps[:last_draw].any()

    episodes.clear()
    trainer.config.noise_hold_until = trainer.global_step  # reached: one policy an episode from here
    trainer.collect(trainer.num_envs, commands)
    assert exploration.hold == 1
    assert sum(len(episodes[i][1]) >= 3 for i in range(trainer.num_envs)) >= 3
    for i in range(trainer.num_envs):
        assert explained(i).all()
    trainer.close()


def test_noise_hold_until_is_validated() -> None:
    with pytest.raises(ValueError, match="noise_hold_until must be >= 0"):
        PCNConfig(noise_strategy="feedback", noise_hold=16, noise_hold_until=-1).validate()
    with pytest.raises(ValueError, match="needs noise_hold > 1"):
        PCNConfig(noise_strategy="feedback", noise_hold_until=1000).validate()
    PCNConfig(noise_strategy="feedback", noise_hold=16, noise_hold_until=1000).validate()
    # a preset's hold and its end belong to its strategy
    config = preset_config("mo-lunar-lander-continuous-deterministic-v0", noise_strategy="mix", noise_hold_until=None)
    assert config.noise_hold == 1 and config.noise_hold_until == 0


def test_greedy_episodes_are_bounded_by_the_episodes_per_iteration() -> None:
    with pytest.raises(ValueError, match="greedy_episodes"):
        preset_config("ccdst-v0", greedy_episodes=11).validate()


def test_evaluation_rollouts_join_the_buffer_and_are_charged_when_asked() -> None:
    for to_buffer in (False, True):
        trainer = fixed_random_buffer_trainer(50, eval_episodes_to_buffer=to_buffer, keep_best=False)
        steps_before, size_before = trainer.global_step, len(trainer.buffer)
        _, points = trainer.evaluate()
        lengths = [int(p["length"]) for p in points]
        if not to_buffer:  # evaluation neither feeds nor charges training
            assert trainer.global_step == steps_before and len(trainer.buffer) == size_before
            trainer.close()
            continue
        assert trainer.global_step == steps_before + sum(lengths)
        added = trainer.buffer.episodes[size_before:]  # the fixed buffer is never pruned
        assert len(added) == len(points) == 5
        for episode, point in zip(added, points, strict=True):
            assert episode.length == point["length"]
            np.testing.assert_allclose(episode.episode_return, point["achieved_return"], rtol=1e-5)
            # stamped with the step at which it joined
            assert episode.step == trainer.global_step
        trainer.close()


def test_keep_by_fidelity_takes_the_most_faithful_of_the_near_best() -> None:
    from agent.pcn import _Snapshot, choose_kept

    def snap(step: int, hv: float, fid: float) -> _Snapshot:
        return _Snapshot(step, {}, [], {"hypervolume": hv, "fidelity": fid}, [])

    runs = [snap(1, 100.0, 0.5), snap(2, 99.5, 1.0), snap(3, 95.0, 1.0), snap(4, 99.9, 0.8)]
    assert choose_kept(runs).step == 2  # 95.0 is more than 1% below the best, 99.5 is not
    assert choose_kept(runs[:1] + runs[2:]).step == 4
    assert choose_kept([snap(1, 50.0, 1.0), snap(2, 50.0, 1.0)]).step == 2  # a full tie: the later
    assert choose_kept([snap(1, 10.0, math.nan), snap(2, 9.95, 0.0)]).step == 2  # nan counts below 0


def test_keep_best_by_fidelity_keeps_that_evaluation_of_a_real_run() -> None:
    evaluations: list[tuple[int, dict]] = []

    from agent.callbacks import Callback

    class Record(Callback):
        def on_evaluation(self, step: int, metrics: dict, points: list) -> None:
            evaluations.append((step, dict(metrics)))

    trainer = PCNTrainer(keep_best_config(keep_best_by="fidelity"), [Record()])
    result = trainer.train()
    best = max(m["hypervolume"] for _, m in evaluations)
    near = [(step, m) for step, m in evaluations if m["hypervolume"] >= 0.99 * best]
    want = max(near, key=lambda e: (e[1]["fidelity"], e[1]["hypervolume"], e[0]))
    assert trainer.restored is not None and trainer.restored.step == want[0]
    assert result.metrics["fidelity"] == want[1]["fidelity"]
    # measured: 10 evaluations, fidelity 0.2-1.0 along the way; the one kept (1,223 steps) delivers
    # all 5 commands (the rule itself, where it differs from the best hypervolume, is tested above)
    assert len(evaluations) == 10 and result.metrics["fidelity"] == 1.0
    trainer.close()


def test_settling_the_front_delivers_more_of_it_and_the_checkpoint_keeps_it(tmp_path: Path) -> None:
    from agent.cli import evaluate_checkpoint
    from agent.compare import evaluate_pcn

    plain = tiny_trainer(1_500, seed=0)
    before = plain.train()
    trainer = tiny_trainer(1_500, seed=0, settle_rounds=4)
    result = trainer.train()
    # settling neither trains nor spends the budget: the same network and steps as without it
    assert result.steps == before.steps
    for name, value in plain.acting_model.state_dict().items():
        assert torch.equal(value, trainer.acting_model.state_dict()[name])
    # measured: 5 of the 6 buffer commands delivered; the sixth, (-4, 5.57) in 4 steps, gets (-5, 5.71)
    # and, lowered to -4.875 on time, delivers it; the front's hypervolume is unchanged
    assert before.metrics["fidelity"] == pytest.approx(5 / 6)
    assert result.metrics["buffer_fidelity"] == before.metrics["fidelity"]
    assert result.metrics["buffer_mean_shortfall"] == before.metrics["mean_shortfall"]
    assert result.metrics["fidelity"] == 1.0
    assert result.metrics["hypervolume"] == pytest.approx(before.metrics["hypervolume"])
    changed = [
        (a["desired_return"], b["desired_return"])
        for a, b in zip(before.front_points, result.front_points, strict=True)
        if a["desired_return"] != b["desired_return"]
    ]
    assert len(changed) == 1 and changed[0][1] == pytest.approx([-4.875, changed[0][0][1]])
    # the settled commands are the run's: asked again, and from the saved checkpoint, they give its front
    again = evaluate_pcn(trainer.policy, trainer.eval_env, trainer.evaluation_commands())
    assert [p["achieved_return"] for p in again] == [p["achieved_return"] for p in result.front_points]
    path = trainer.save(tmp_path / "ck")
    replay = evaluate_checkpoint(path, episodes=1, seed=0)
    assert [p["desired_return"] for p in replay["points"]] == [p["desired_return"] for p in result.front_points]
    assert replay["metrics"]["fidelity"] == 1.0
    assert load_checkpoint(path).meta.metrics["buffer_fidelity"] == pytest.approx(5 / 6)
    # With nearby horizons first (settle_horizons), the same missed command is delivered as the
    # buffer gave it, (-4, 5.57), asked at another horizon (`pcn eval --settle-horizons 8` on this
    # run, tests/agent/test_cli.py): the same network, a larger hypervolume, the checkpoint keeps it.
    far = tiny_trainer(1_500, seed=0, settle_rounds=4, settle_horizons=8)
    wide = far.train()
    assert wide.steps == before.steps and wide.metrics["fidelity"] == 1.0
    assert wide.metrics["hypervolume"] > result.metrics["hypervolume"]
    moved = [
        (a, b)
        for a, b in zip(before.front_points, wide.front_points, strict=True)
        if a["desired_horizon"] != b["desired_horizon"]
    ]
    assert len(moved) == 1 and moved[0][1]["desired_return"] == moved[0][0]["desired_return"]
    assert [a["desired_return"] for a in before.front_points] == [b["desired_return"] for b in wide.front_points]
    saved = evaluate_checkpoint(far.save(tmp_path / "far"), episodes=1, seed=0)
    assert [p["achieved_return"] for p in saved["points"]] == [p["achieved_return"] for p in wide.front_points]
    far.close()
    plain.close()
    trainer.close()


def test_a_decaying_learning_rate_is_stepped_with_and_logged_every_iteration() -> None:
    seen: list[tuple[int, float, float]] = []

    class Rates(Callback):
        def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
            seen.append((step, metrics["learning_rate"], trainer.optimizer.lr))

    trainer = tiny_trainer(
        steps=400,
        learning_rate=0.01,
        learning_rate_schedule="linear",
        learning_rate_decay_start=0.0,
        learning_rate_final=0.0,
    )
    trainer.callbacks.append(Rates())
    steps_at_updates: list[int] = []
    original = trainer.update

    def update(polish: bool = False) -> float:
        # the rate the updates run with is the schedule's at the step the iteration started
        steps_at_updates.append(trainer.global_step)
        assert trainer.optimizer.lr == pytest.approx(0.01 * (1 - trainer.global_step / 400))
        return original(polish)

    trainer.update = update  # type: ignore[method-assign]
    trainer.train()
    assert steps_at_updates and len(seen) >= 3
    rates = [logged for _, logged, _ in seen]
    assert all(a > b for a, b in itertools.pairwise(rates))  # falling every iteration
    assert all(logged == used for _, logged, used in seen)
    assert rates[0] < 0.01 and rates[-1] > 0.0
    trainer.close()


def test_command_features_are_standardised_by_the_warm_up_commands_and_saved(tmp_path: Path) -> None:
    """With command features the trainer fixes their standardisation to the warm-up episodes'
    commands (every step's return-to-go and horizon, scaled), in the acting average too; the
    checkpoint (format 3) carries features, statistics and frequencies, and acts as the trainer."""
    trainer = tiny_trainer(steps=0, command_features=16, ema_decay=0.5)
    trainer.train()  # warm-up only
    assert trainer.acting_model is not trainer.model
    episodes = trainer.buffer.episodes
    returns = np.concatenate([e.returns_to_go for e in episodes])
    horizons = np.concatenate([np.arange(e.length, 0, -1) for e in episodes])
    scaled = np.column_stack([returns, horizons]) * np.asarray(trainer.config.scaling_factor)
    for model in (trainer.model, trainer.acting_model):
        np.testing.assert_allclose(model.command_shift.numpy(), scaled.mean(axis=0), rtol=1e-5)
        np.testing.assert_allclose(model.command_scale.numpy(), scaled.std(axis=0), rtol=1e-5)
    assert np.all(scaled.std(axis=0) > 0.01)  # CCDST's warm-up varies in time, treasure and horizon
    other = tiny_trainer(steps=0, seed=1, command_features=16)
    assert not torch.equal(other.model.command_frequencies, trainer.model.command_frequencies)
    other.close()

    loaded = load_checkpoint(trainer.save(tmp_path / "features"))
    assert loaded.meta.format_version == 3
    assert (loaded.meta.model.command_features, loaded.meta.model.command_feature_scale) == (16, 3.0)
    assert torch.equal(loaded.policy.model.command_frequencies, trainer.acting_model.command_frequencies)
    assert torch.equal(loaded.policy.model.command_shift, trainer.acting_model.command_shift)
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 4, (32, 2)).astype(np.float32)
    desired = np.column_stack([-rng.integers(1, 7, 32), rng.uniform(0, 6, 32)]).astype(np.float32)
    horizon = rng.integers(1, 7, 32).astype(np.float32)
    np.testing.assert_array_equal(loaded.policy.act(obs, desired, horizon), trainer.policy.act(obs, desired, horizon))
    trainer.close()
