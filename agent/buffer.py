"""The episode buffer of PCN, pruned by the dominating score.

Each episode is stored as arrays (observations, actions, returns-to-go), so a batch of
(episode, timestep) pairs is gathered with one fancy-indexing operation over a flat copy that is
rebuilt only when the buffer changes (once per training iteration), not per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import moocore
import numpy as np

DUPLICATE_PENALTY = 1e-5


@dataclass
class Episode:
    """One stored episode. `returns_to_go[t]` is the (discounted) return from step t to the end."""

    observations: np.ndarray
    actions: np.ndarray
    returns_to_go: np.ndarray
    step: int

    @property
    def episode_return(self) -> np.ndarray:
        return self.returns_to_go[0]

    @property
    def length(self) -> int:
        return int(self.returns_to_go.shape[0])


def returns_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """Reverse cumulative (discounted) sum of a (T, d) reward array."""
    rewards = np.asarray(rewards, dtype=np.float64)
    if gamma == 1.0:
        return np.cumsum(rewards[::-1], axis=0)[::-1].astype(np.float32)
    out = np.empty_like(rewards)
    running = np.zeros(rewards.shape[1])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = rewards[t] + gamma * running
        out[t] = running
    return out.astype(np.float32)


def non_dominated_mask(points: np.ndarray) -> np.ndarray:
    """Boolean mask of the points no other point dominates (maximisation; duplicates all kept)."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    return np.asarray(moocore.is_nondominated(points, maximise=True, keep_weakly=True), dtype=bool)


def distinct_non_dominated(returns: np.ndarray, lengths: list[int], decimals: int = 6) -> list[int]:
    """Indices of one entry per distinct non-dominated return (equal to `decimals`), the shortest
    of equal ones, in the order each distinct return first occurs."""
    returns = np.asarray(returns, dtype=np.float64)
    chosen: dict[bytes, int] = {}
    for i in np.flatnonzero(non_dominated_mask(returns)):
        key = np.round(returns[i], decimals).tobytes()
        if key not in chosen or lengths[i] < lengths[chosen[key]]:
            chosen[key] = int(i)
    return list(chosen.values())


def crowding_distance(points: np.ndarray) -> np.ndarray:
    """NSGA-II crowding distance (Deb et al.) of each point, objectives normalised by their range.

    For every objective the points are sorted and each interior point scores the normalised gap
    between its two neighbours; scores are summed over objectives. Boundary points score infinity,
    so they are never counted as crowded.
    """
    points = np.asarray(points, dtype=np.float64)
    n, dims = points.shape
    if n <= 2:
        return np.full(n, np.inf)
    span = np.ptp(points, axis=0)
    normalised = (points - points.min(axis=0)) / np.where(span > 0, span, 1.0)
    order = np.argsort(normalised, axis=0, kind="stable")
    sorted_values = np.take_along_axis(normalised, order, axis=0)
    gaps = np.empty((n, dims))
    gaps[1:-1] = sorted_values[2:] - sorted_values[:-2]
    gaps[0] = gaps[-1] = np.inf
    distance = np.zeros((n, dims))
    np.put_along_axis(distance, order, gaps, axis=0)
    return distance.sum(axis=1)


def dominating_score(returns: np.ndarray, crowding_threshold: float = 0.2) -> np.ndarray:
    """Score for pruning: higher is kept. Section 1.11 of the thesis, as in the original PCN code.

    The score is the negative L2 distance to the nearest non-dominated return (0 on the front).
    Every point but one representative of each distinct non-dominated return loses a small constant,
    so duplicates go first. Points whose crowding distance is at most `crowding_threshold` have their
    (negative) score doubled: they are pushed further from the front. The thesis's equation 1.14
    writes this as halving; halving a negative score would favour crowded points, against the stated
    purpose, so we follow the original implementation (Reymond et al., 2022).
    """
    returns = np.asarray(returns, dtype=np.float64)
    n = returns.shape[0]
    if n == 0:
        return np.zeros(0)
    nd_mask = non_dominated_mask(returns)
    nd_indices = np.flatnonzero(nd_mask)
    front = returns[nd_indices]
    distances = np.linalg.norm(returns[:, None, :] - front[None, :, :], axis=-1)
    score = -distances.min(axis=1)

    _, first = np.unique(front, axis=0, return_index=True)
    duplicate = np.ones(n, dtype=bool)
    duplicate[nd_indices[first]] = False
    score[duplicate] -= DUPLICATE_PENALTY

    crowded = crowding_distance(returns) <= crowding_threshold
    score[crowded] *= 2.0
    return score


@dataclass
class Batch:
    observations: np.ndarray
    actions: np.ndarray
    desired_returns: np.ndarray
    desired_horizons: np.ndarray


class EpisodeBuffer:
    """At most `max_size` episodes, the ones with the highest dominating score."""

    def __init__(self, max_size: int, gamma: float = 1.0, crowding_threshold: float = 0.2) -> None:
        self.max_size = max_size
        self.gamma = gamma
        self.crowding_threshold = crowding_threshold
        self.episodes: list[Episode] = []
        self._flat: tuple[np.ndarray, ...] | None = None
        self._front: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.episodes)

    def add(self, observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray, step: int) -> Episode:
        episode = Episode(
            observations=np.asarray(observations, dtype=np.float32),
            actions=np.asarray(actions),
            returns_to_go=returns_to_go(rewards, self.gamma),
            step=step,
        )
        self.episodes.append(episode)
        self._flat = self._front = None
        return episode

    def returns(self) -> np.ndarray:
        if not self.episodes:
            return np.zeros((0, 0), dtype=np.float32)
        return np.stack([e.episode_return for e in self.episodes])

    def scores(self) -> np.ndarray:
        return dominating_score(self.returns(), self.crowding_threshold)

    def prune(self) -> None:
        """Keep the `max_size` episodes with the highest dominating score (newest first on ties)."""
        if len(self.episodes) <= self.max_size:
            return
        scores = self.scores()
        steps = np.array([e.step for e in self.episodes])
        order = np.lexsort((-steps, -scores))  # by score, then the newer episode
        keep = np.sort(order[: self.max_size])
        self.episodes = [self.episodes[i] for i in keep]
        self._flat = self._front = None

    def top(self, n: int) -> list[Episode]:
        """The `n` episodes with the highest dominating score."""
        scores = self.scores()
        order = np.argsort(-scores, kind="stable")[:n]
        return [self.episodes[i] for i in order]

    def non_dominated(self) -> list[Episode]:
        """One episode per distinct non-dominated return (the shortest of equal returns)."""
        if not self.episodes:
            return []
        lengths = [e.length for e in self.episodes]
        return [self.episodes[i] for i in distinct_non_dominated(self.returns(), lengths)]

    def steps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every stored step's observation, action, return-to-go and horizon (cached until the buffer
        changes): what training feeds the network."""
        observations, actions, rtg, horizons = self._flatten()[2:]
        return observations, actions, rtg, horizons

    def _flatten(self) -> tuple[np.ndarray, ...]:
        if self._flat is None:
            lengths = np.array([e.length for e in self.episodes])
            offsets = np.concatenate(([0], np.cumsum(lengths)[:-1]))
            observations = np.concatenate([e.observations for e in self.episodes])
            actions = np.concatenate([e.actions for e in self.episodes])
            rtg = np.concatenate([e.returns_to_go for e in self.episodes])
            horizons = np.concatenate([np.arange(e.length, 0, -1, dtype=np.float32) for e in self.episodes])
            self._flat = (lengths, offsets, observations, actions, rtg, horizons)
        return self._flat

    def _front_indices(self) -> np.ndarray:
        """Buffer indices of `non_dominated()`'s episodes, cached until the buffer changes."""
        if self._front is None:
            chosen = {id(e) for e in self.non_dominated()}
            self._front = np.array([i for i, e in enumerate(self.episodes) if id(e) in chosen], dtype=np.int64)
        return self._front

    def sample(
        self, batch_size: int, rng: np.random.Generator, by_step: bool = False, front_fraction: float = 0.0
    ) -> Batch:
        """Episodes uniformly, then a timestep uniformly within each (as in the original PCN); with
        `by_step` every stored step equally likely, so a long episode weighs by its length.

        With `front_fraction` > 0, that share of the batch (rounded) comes from the non-dominated
        episodes only, drawn the same way (an episode, then a timestep; or by step), and the rest from
        the whole buffer.
        """
        observations, actions, rtg, horizons = self._flatten()[2:]
        front_count = round(batch_size * front_fraction)
        parts = []
        if front_count:
            parts.append(self._draw(self._front_indices(), front_count, rng, by_step))
        parts.append(self._draw(None, batch_size - front_count, rng, by_step))
        flat = np.concatenate(parts) if len(parts) > 1 else parts[0]
        return Batch(observations[flat], actions[flat], rtg[flat], horizons[flat])

    def _draw(self, episodes: np.ndarray | None, count: int, rng: np.random.Generator, by_step: bool) -> np.ndarray:
        """`count` flat step indices from `episodes` (None: all of them)."""
        lengths, offsets = self._flatten()[:2]
        if episodes is None:  # the whole buffer, exactly as before front_fraction existed
            if by_step:
                return rng.integers(0, int(lengths.sum()), size=count)
            episode_index = rng.integers(0, len(self.episodes), size=count)
        elif by_step:
            # every step of the chosen episodes equally likely: pick by cumulative length
            chosen_lengths = lengths[episodes]
            cumulative = np.cumsum(chosen_lengths)
            position = rng.integers(0, int(cumulative[-1]), size=count)
            which = np.searchsorted(cumulative, position, side="right")
            start = cumulative[which] - chosen_lengths[which]
            return offsets[episodes][which] + (position - start)
        else:
            episode_index = episodes[rng.integers(0, episodes.size, size=count)]
        t = (rng.random(count) * lengths[episode_index]).astype(np.int64)
        return offsets[episode_index] + t
