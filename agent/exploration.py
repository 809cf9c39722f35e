"""Exploration noise for continuous actions (thesis appendix A).

Every strategy acts per action dimension, is scaled by half the action range (so a ratio of 1 spans
the whole Box), and clips to the bounds (unless the caller asks for the unclipped noisy action: the
trainer with `clip_targets` off, which clips what the environment is handed itself). The ratio
decays linearly (appendix A.1): ``max(start * (1 - step / cutoff), floor)``; with the trainer's
``noise_ladder`` each episode of a collection gets its own fraction of it. All randomness comes from the one seeded
``numpy.random.Generator`` the trainer owns.

Strategies (appendix A.2 and one addition):

- ``mix``: convex mix with a uniform action, ``(1 - r) * a + r * u``, u uniform in the bounds
  (drawn afresh every step, or with ``hold`` > 1 held for that many steps of an episode);
- ``feedback``: convex mix with a random state-feedback policy drawn per episode,
  ``(1 - r) * a + r * rho(s)``, ``rho(s) = center + h * tanh(K [s; 1])`` with K's entries
  ``N(0, gain^2 / (d + 1))`` for d observation dimensions: the exploring part of an episode is a
  smooth function of the state, a closed-loop controller, instead of a sequence indexed by time
  (in the spirit of state-dependent exploration, Raffin et al., "Smooth exploration for robotic
  reinforcement learning", CoRL 2021);
- ``uniform``: additive uniform, ``a + r * h * U(-1, 1)``;
- ``gaussian``: additive Gaussian, ``a + r * h * N(0, 1)``;
- ``epsilon``: each dimension replaced by a uniform value with probability r;
- ``pink``: additive temporally correlated noise, ``a + r * h * c_t``, where c is a unit-variance
  coloured (1/f^beta) sequence drawn per episode, so a push lasts long enough to matter in sparse
  tasks such as the mountain car (Eberhard et al., "Pink noise is all you need", ICLR 2023).
"""

from __future__ import annotations

import numpy as np


def noise_ratio(step: int, start: float, cutoff: int, floor: float) -> float:
    """Linearly decayed noise ratio: `start` at step 0, `floor` from step `cutoff` on (constant if 0)."""
    if cutoff <= 0:
        return float(start)
    return float(max(start * (1.0 - step / cutoff), floor))


def coloured_noise(beta: float, length: int, dims: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance Gaussian noise with power spectrum 1/f^beta, shape (length, dims).

    Drawn in the frequency domain: complex Gaussian coefficients scaled by f^(-beta/2), then an inverse
    real FFT. beta = 0 is white noise, 1 pink, 2 red (Brownian).
    """
    length = max(int(length), 2)
    freqs = np.fft.rfftfreq(length)
    freqs[0] = freqs[1]  # the DC bin gets the lowest frequency's weight instead of infinity
    scale = freqs ** (-beta / 2.0)
    real = rng.standard_normal((dims, freqs.size)) * scale
    imag = rng.standard_normal((dims, freqs.size)) * scale
    imag[:, 0] = 0.0
    if length % 2 == 0:
        imag[:, -1] = 0.0
    signal = np.fft.irfft(real + 1j * imag, n=length, axis=-1)
    std = signal.std(axis=-1, keepdims=True)
    signal = signal / np.where(std > 0, std, 1.0)
    return signal.T.astype(np.float32)


class Exploration:
    """Perturbs a batch of greedy actions, one row per environment of the lock-step collection."""

    def __init__(
        self,
        strategy: str,
        low: np.ndarray,
        high: np.ndarray,
        rng: np.random.Generator,
        num_envs: int,
        episode_length: int,
        beta: float = 1.0,
        coloured_warmup: bool = False,
        hold: int = 1,
        feedback_gain: float = 2.0,
        feedback_share: float = 0.0,
    ) -> None:
        self.strategy = strategy
        self.low = np.asarray(low, dtype=np.float32)
        self.high = np.asarray(high, dtype=np.float32)
        finite = np.isfinite(self.low) & np.isfinite(self.high)
        self.half_range = np.where(finite, (self.high - self.low) / 2.0, 1.0).astype(np.float32)
        self.center = np.where(finite, (self.high + self.low) / 2.0, 0.0).astype(np.float32)
        self.rng = rng
        self.episode_length = max(int(episode_length), 2)
        self.beta = beta
        self.uses_coloured = strategy == "pink" or coloured_warmup
        self.dims = self.low.shape[0]
        self._coloured: list[np.ndarray] = [np.zeros((0, self.dims), np.float32)] * num_envs
        self.hold = max(int(hold), 1)
        # the mix's held uniform draw per environment and the episode step it was drawn at (-1: none yet)
        self._held = np.zeros((num_envs, self.dims), np.float32)
        self._held_at = np.full(num_envs, -1, np.int64)
        # the feedback strategy's gain matrix per environment (allocated once the observation size is
        # known), and whether this episode has drawn it yet
        self.feedback_gain = float(feedback_gain)
        self._gains = np.zeros((num_envs, self.dims, 0), np.float32)
        self._gains_drawn = np.zeros(num_envs, dtype=bool)
        # the mix's episodes that mix with a feedback policy instead of the uniform draw (drawn per episode)
        self.feedback_share = float(feedback_share)
        self._mix_feedback = np.zeros(num_envs, dtype=bool)

    def start_episode(self, env_index: int) -> None:
        """A new episode in environment `env_index`: draw its coloured sequence where one is used, and
        forget its held uniform draw."""
        self._held_at[env_index] = -1
        self._gains_drawn[env_index] = False
        if self.strategy == "mix" and self.feedback_share > 0.0:
            self._mix_feedback[env_index] = self.rng.random() < self.feedback_share
        if self.uses_coloured:
            self._coloured[env_index] = coloured_noise(self.beta, self.episode_length, self.dims, self.rng)

    def coloured(self, env_index: int, t: int) -> np.ndarray:
        sequence = self._coloured[env_index]
        if sequence.shape[0] == 0:
            sequence = self._coloured[env_index] = coloured_noise(self.beta, self.episode_length, self.dims, self.rng)
        return sequence[t % sequence.shape[0]]

    def uniform_actions(self, count: int) -> np.ndarray:
        return (self.center + self.half_range * self.rng.uniform(-1.0, 1.0, (count, self.dims))).astype(np.float32)

    def held_uniform_actions(self, env_indices: np.ndarray, timesteps: np.ndarray) -> np.ndarray:
        """One uniform action per row, each environment's drawn afresh every `hold` steps of its episode
        (and at its first step) and repeated in between."""
        env_indices = np.asarray(env_indices, dtype=np.int64)
        timesteps = np.asarray(timesteps, dtype=np.int64)
        drawn_at = self._held_at[env_indices]
        redraw = (drawn_at < 0) | (timesteps - drawn_at >= self.hold)
        if redraw.any():
            # one draw for all of them, row after row, as many single draws in row order would be
            self._held[env_indices[redraw]] = self.uniform_actions(int(redraw.sum()))
            self._held_at[env_indices[redraw]] = timesteps[redraw]
        return self._held[env_indices]

    def feedback_actions(
        self, env_indices: np.ndarray, observations: np.ndarray | None, timesteps: np.ndarray | None = None
    ) -> np.ndarray:
        """Each row's action under its environment's random feedback policy for this episode (its gain
        matrix drawn at first use after `start_episode`, in row order; the feedback strategy with
        `hold` > 1 draws a new one every `hold` steps of the episode)."""
        if observations is None:
            raise ValueError("feedback exploration needs the observations")
        observations = np.asarray(observations, dtype=np.float32).reshape(len(env_indices), -1)
        features = np.concatenate([observations, np.ones((observations.shape[0], 1), np.float32)], axis=1)
        scale = self.feedback_gain / np.sqrt(features.shape[1])
        env_indices = np.asarray(env_indices, dtype=np.int64)
        if self._gains.shape[2] != features.shape[1]:
            self._gains = np.zeros((self._gains.shape[0], self.dims, features.shape[1]), np.float32)
            self._gains_drawn[:] = False
        redraw = ~self._gains_drawn[env_indices]
        timed = self.strategy == "feedback" and self.hold > 1 and timesteps is not None
        if timed:
            steps = np.asarray(timesteps, dtype=np.int64)
            redraw |= steps - self._held_at[env_indices] >= self.hold
        if redraw.any():
            rows = env_indices[redraw]
            # one draw for all of them, row after row, as many single draws in row order would be
            self._gains[rows] = scale * self.rng.standard_normal((rows.size, self.dims, features.shape[1]))
            self._gains_drawn[rows] = True
            if timed:
                self._held_at[rows] = steps[redraw]
        pre = np.einsum("nij,nj->ni", self._gains[env_indices], features)
        return (self.center + self.half_range * np.tanh(pre)).astype(np.float32)

    def feedback_policy(self, env_index: int) -> np.ndarray | None:
        """The gain matrix K of environment `env_index`'s current feedback policy (action dimensions x
        observation dimensions + 1), or None before its episode has drawn one."""
        return self._gains[env_index].copy() if self._gains_drawn[env_index] else None

    def perturb(
        self,
        actions: np.ndarray,
        ratio: float | np.ndarray,
        env_indices: np.ndarray,
        timesteps: np.ndarray,
        clip: bool = True,
        observations: np.ndarray | None = None,
    ) -> np.ndarray:
        """Noisy copies of `actions` (rows belong to `env_indices` at their `timesteps`, in
        `observations`, which the feedback strategy needs), clipped to the bounds unless `clip` is
        False. `ratio` is one for all rows or one per row."""
        actions = np.asarray(actions, dtype=np.float32)
        n = actions.shape[0]
        if not isinstance(ratio, float | int):  # one per row, broadcast over the action dimensions
            ratio = np.asarray(ratio, dtype=np.float32).reshape(n, 1)
        if self.strategy == "none" or np.all(ratio <= 0.0):
            noisy = actions
        elif self.strategy == "mix":
            uniform = self.uniform_actions(n) if self.hold == 1 else self.held_uniform_actions(env_indices, timesteps)
            if self.feedback_share > 0.0:
                rows = self._mix_feedback[np.asarray(env_indices, dtype=np.int64)]
                if rows.any():  # `uniform` is a fresh array either way, so it is written in place
                    chosen = None if observations is None else np.asarray(observations)[rows]
                    uniform[rows] = self.feedback_actions(np.asarray(env_indices)[rows], chosen)
            noisy = (1.0 - ratio) * actions + ratio * uniform
        elif self.strategy == "feedback":
            noisy = (1.0 - ratio) * actions + ratio * self.feedback_actions(env_indices, observations, timesteps)
        elif self.strategy == "uniform":
            noisy = actions + ratio * self.half_range * self.rng.uniform(-1.0, 1.0, actions.shape)
        elif self.strategy == "gaussian":
            noisy = actions + ratio * self.half_range * self.rng.standard_normal(actions.shape)
        elif self.strategy == "epsilon":
            replace = self.rng.random(actions.shape) < ratio
            noisy = np.where(replace, self.uniform_actions(n), actions)
        elif self.strategy == "pink":
            sequence = np.stack([self.coloured(int(i), int(t)) for i, t in zip(env_indices, timesteps, strict=True)])
            noisy = actions + ratio * self.half_range * sequence
        else:
            raise ValueError(f"unknown exploration strategy {self.strategy!r}")
        if not clip:
            return np.asarray(noisy, dtype=np.float32)
        return np.clip(noisy, self.low, self.high).astype(np.float32)

    def random_actions(self, kind: str, env_indices: np.ndarray, timesteps: np.ndarray) -> np.ndarray:
        """Warm-up actions: independent uniform, or coloured noise spanning the whole range."""
        if kind == "pink":
            sequence = np.stack([self.coloured(int(i), int(t)) for i, t in zip(env_indices, timesteps, strict=True)])
            return np.clip(self.center + self.half_range * sequence, self.low, self.high).astype(np.float32)
        return np.clip(self.uniform_actions(len(env_indices)), self.low, self.high)
