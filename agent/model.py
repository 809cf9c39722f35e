"""The PCN network: a state embedding times a command embedding, then an MLP head.

The command is (desired return, desired horizon) multiplied by a per-objective scaling factor
(thesis appendix A.3). Three heads:

- ``mse`` (the thesis's): regresses one action vector with mean squared error; where the action
  space has finite bounds it may be squashed by tanh and rescaled to them. Where different episodes
  took different actions in the same state for the same command, it learns their average, which is
  often no episode's action (a car that pushes neither way, an engine that dithers at zero).
- ``bins``: a categorical distribution per action dimension over ``action_bins`` evenly spaced
  values from the lower to the upper bound (as RT-1 discretises each dimension), trained with the
  cross-entropy the discrete head uses, on a two-hot target (the two bins around the action,
  weighted by nearness) so no precision is lost between bins. Acting greedily it takes the most
  likely bin and refines it by the probability-weighted mean of that bin and its two neighbours: it
  commits to one mode and stays exact inside it.
- ``mixture``: a mixture of ``action_components`` Gaussians over the whole action vector (a mixture
  density network), trained by negative log-likelihood; it acts on the mean of its most likely
  component. Unlike ``bins``, it keeps the action dimensions of one mode together (the lander's
  main and side engine fire as one episode fired them).
- discrete action spaces: logits, cross-entropy, argmax.

The command embedding is the thesis's sigmoid of a linear map of the scaled command, or (with
``command_features``) of random Fourier features of it: sines and cosines of random projections of
the command standardised by the warm-up episodes' statistics (Tancik et al. 2020). A linear map of
commands a few hundredths apart gives nearly the same embedding, so a network that must tell apart
episodes from one start state by their commands alone (the deterministic lander's front) learns them
slowly; the features spread such commands apart at the frequencies drawn.

Scaling factor, bounds, bin values and the command features' statistics and frequencies are
buffers, so they travel with the weights in the checkpoint.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

ActionHead = Literal["mse", "bins", "mixture"]
ACTION_HEADS: tuple[str, ...] = ("mse", "bins", "mixture")
MAX_COMMAND_FEATURES = 4096
LOG_STD_RANGE = (-7.0, 1.0)
"""Bounds of the mixture components' log standard deviations, so the likelihood stays finite."""


@dataclass(frozen=True)
class ModelSpec:
    """The constructor arguments of `PCNModel`; saved in checkpoint.json to rebuild the network."""

    obs_dim: int
    action_dim: int
    reward_dim: int
    hidden_dim: int
    continuous: bool
    tanh_output: bool
    action_head: str = "mse"
    """How continuous actions are represented: "mse" (one regressed vector) or "bins"."""
    action_bins: int = 0
    """Bins per action dimension of the "bins" head (0 for the others)."""
    action_components: int = 0
    """Gaussian components of the "mixture" head (0 for the others)."""
    quantized: bool = False
    """Bins head only: actions are exactly bin values. Training executed and stored the bin nearest
    to each (noisy) action, so the greedy action is the most likely bin's value, unrefined, and a
    stored episode is one the greedy policy can repeat exactly (as with discrete actions)."""
    normalize_observations: bool = False
    """Observations are shifted and scaled (buffers `obs_shift`, `obs_scale`) before the embedding."""
    command_features: int = 0
    """Random Fourier features of the command: the command embedding sees sin and cos of this many
    random projections of the standardised command (buffers `command_shift`, `command_scale`,
    `command_frequencies`); 0: the scaled command itself, the thesis's."""
    command_feature_scale: float = 0.0
    """Standard deviation of the features' frequencies, per unit of a standardised command (0 where
    there are no features)."""

    def __post_init__(self) -> None:
        if self.action_head not in ACTION_HEADS:
            raise ValueError(f"action_head must be one of {ACTION_HEADS}, got {self.action_head!r}")
        if self.action_head != "mse" and self.tanh_output:
            raise ValueError(f"tanh_output is for the mse head; the {self.action_head} head must have it off")
        if self.action_head == "bins":
            if not self.continuous:
                raise ValueError("the bins head is for continuous (Box) actions")
            if not 2 <= self.action_bins <= 1024:
                raise ValueError(f"action_bins must be in [2, 1024], got {self.action_bins}")
        elif self.action_bins != 0:
            raise ValueError(f"action_bins is only for the bins head, got {self.action_bins}")
        if self.quantized and self.action_head != "bins":
            raise ValueError("quantized actions are for the bins head")
        if self.action_head == "mixture":
            if not self.continuous:
                raise ValueError("the mixture head is for continuous (Box) actions")
            if not 1 <= self.action_components <= 64:
                raise ValueError(f"action_components must be in [1, 64], got {self.action_components}")
        elif self.action_components != 0:
            raise ValueError(f"action_components is only for the mixture head, got {self.action_components}")
        if not 0 <= self.command_features <= MAX_COMMAND_FEATURES:
            raise ValueError(f"command_features must be in [0, {MAX_COMMAND_FEATURES}], got {self.command_features}")
        if self.command_features:
            scale = self.command_feature_scale
            if not (isinstance(scale, (int, float)) and math.isfinite(scale) and 0 < scale <= 1000):
                raise ValueError(f"command_feature_scale must be in (0, 1000], got {scale!r}")
        elif self.command_feature_scale != 0:
            scale = self.command_feature_scale
            raise ValueError(f"command_feature_scale is only for command_features > 0, got {scale}")

    @property
    def command_input_dim(self) -> int:
        """Width of the command embedding's input."""
        return 2 * self.command_features if self.command_features else self.reward_dim + 1

    @property
    def output_dim(self) -> int:
        """Width of the head's last layer."""
        if self.action_head == "bins":
            return self.action_dim * self.action_bins
        if self.action_head == "mixture":  # per component: a logit, a mean and a log-std per dimension
            return self.action_components * (1 + 2 * self.action_dim)
        return self.action_dim

    def to_dict(self) -> dict[str, int | float | bool | str]:
        return asdict(self)


class PCNModel(nn.Module):
    """Maps (observation, desired return, desired horizon) to the head's output: an action (mse),
    per-dimension bin logits (bins) or action logits (discrete). `greedy` turns it into actions."""

    scaling_factor: torch.Tensor
    action_scale: torch.Tensor
    action_bias: torch.Tensor
    bin_values: torch.Tensor
    obs_shift: torch.Tensor
    obs_scale: torch.Tensor
    command_shift: torch.Tensor
    command_scale: torch.Tensor
    command_frequencies: torch.Tensor

    def __init__(
        self,
        spec: ModelSpec,
        scaling_factor: np.ndarray,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
        feature_seed: int = 0,
    ) -> None:
        """`feature_seed` draws the command features' frequencies (a loaded checkpoint's replace them)."""
        super().__init__()
        self.spec = spec
        scaling = np.asarray(scaling_factor, dtype=np.float32)
        if scaling.shape != (spec.reward_dim + 1,):
            raise ValueError(f"scaling_factor needs {spec.reward_dim + 1} entries, got shape {scaling.shape}")
        self.register_buffer("scaling_factor", torch.as_tensor(scaling))
        # Unbounded (or discrete) actions keep the identity transform: scale 1, bias 0.
        low = -np.ones(spec.action_dim, np.float32) if action_low is None else action_low
        high = np.ones(spec.action_dim, np.float32) if action_high is None else action_high
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            low, high = -np.ones(spec.action_dim, np.float32), np.ones(spec.action_dim, np.float32)
        low_t = torch.as_tensor(np.asarray(low, dtype=np.float32))
        high_t = torch.as_tensor(np.asarray(high, dtype=np.float32))
        self.register_buffer("action_scale", (high_t - low_t) / 2.0)
        self.register_buffer("action_bias", (high_t + low_t) / 2.0)
        if spec.action_head == "bins":
            if action_low is None or action_high is None or not np.all(np.isfinite(low) & np.isfinite(high)):
                raise ValueError("the bins head needs finite action bounds")
            fractions = torch.linspace(0.0, 1.0, spec.action_bins)
            self.register_buffer("bin_values", low_t[:, None] + (high_t - low_t)[:, None] * fractions[None, :])

        if spec.normalize_observations:
            self.register_buffer("obs_shift", torch.zeros(spec.obs_dim))
            self.register_buffer("obs_scale", torch.ones(spec.obs_dim))
        if spec.command_features:
            self.register_buffer("command_shift", torch.zeros(spec.reward_dim + 1))
            self.register_buffer("command_scale", torch.ones(spec.reward_dim + 1))
            generator = torch.Generator().manual_seed(feature_seed)
            frequencies = torch.randn(spec.reward_dim + 1, spec.command_features, generator=generator)
            self.register_buffer("command_frequencies", frequencies * spec.command_feature_scale)

        hidden = spec.hidden_dim
        state, command, hidden_layer, last = (
            nn.Linear(spec.obs_dim, hidden),
            nn.Linear(spec.command_input_dim, hidden),
            nn.Linear(hidden, hidden),
            nn.Linear(hidden, spec.output_dim),
        )
        self.state_embedding = nn.Sequential(state, nn.Sigmoid())
        self.command_embedding = nn.Sequential(command, nn.Sigmoid())
        self.head = nn.Sequential(hidden_layer, nn.ReLU(), last)
        # The four linear layers, for `forward` (a plain tuple: not registered twice, not in the state dict).
        self._linears = (state, command, hidden_layer, last)

    def forward(
        self, observation: torch.Tensor, desired_return: torch.Tensor, desired_horizon: torch.Tensor
    ) -> torch.Tensor:
        """Batched forward pass; `desired_horizon` has shape (batch, 1). The bins head returns
        logits of shape (batch, action_dim, action_bins)."""
        command = torch.cat((desired_return, desired_horizon), dim=-1).mul_(self.scaling_factor)
        if self.spec.normalize_observations:
            observation = (observation - self.obs_shift) / self.obs_scale
        if self.spec.command_features:
            projected = ((command - self.command_shift) / self.command_scale) @ self.command_frequencies
            command = torch.cat((projected.sin(), projected.cos()), dim=-1)
        # The modules' own computation (state_embedding, command_embedding, head), spelled out as
        # addmm with in-place activations: the same values and gradients bit for bit, without a
        # module call per layer. At the lander's sizes that call overhead was a third of an acting
        # forward pass and an eighth of a training step (docs/results.md, "A leaner forward pass").
        state, command_layer, hidden, last = self._linears
        fused = (
            torch.addmm(state.bias, observation, state.weight.t()).sigmoid_()
            * torch.addmm(command_layer.bias, command, command_layer.weight.t()).sigmoid_()
        )
        out = torch.addmm(last.bias, torch.addmm(hidden.bias, fused, hidden.weight.t()).relu_(), last.weight.t())
        if self.spec.action_head == "bins":
            return out.reshape(out.shape[0], self.spec.action_dim, self.spec.action_bins)
        if self.spec.action_head == "mixture":
            return out
        if self.spec.continuous and self.spec.tanh_output:
            out = torch.tanh(out) * self.action_scale + self.action_bias
        return out

    def greedy(self, output: torch.Tensor) -> torch.Tensor:
        """The greedy continuous action of a head output (mse: the output itself; bins: the most
        likely bin, refined by the probability-weighted mean over it and its two neighbours)."""
        if self.spec.action_head == "mixture":
            logits, means, _ = self.mixture(output)
            best = logits.argmax(dim=-1)
            return means[torch.arange(output.shape[0], device=output.device), best]
        if self.spec.action_head != "bins":
            return output
        probs = torch.softmax(output, dim=-1)
        best = probs.argmax(dim=-1, keepdim=True)
        if self.spec.quantized:
            return torch.gather(self.bin_values.expand(output.shape[0], -1, -1), -1, best).squeeze(-1)
        window = (best + torch.arange(-1, 2, device=output.device)).clamp(0, self.spec.action_bins - 1)
        weights = torch.gather(probs, -1, window)
        # at an edge the clamped window repeats the edge bin: count it once
        repeated = torch.cat(
            (torch.zeros_like(window[..., :1], dtype=torch.bool), window[..., 1:] == window[..., :-1]), -1
        )
        weights = weights.masked_fill(repeated, 0.0)
        values = torch.gather(self.bin_values.expand(output.shape[0], -1, -1), -1, window)
        return (weights * values).sum(-1) / weights.sum(-1)

    def loss(self, output: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The training loss of a head output against the actions taken: MSE (mse head),
        cross-entropy on two-hot bin targets (bins head) or on the action index (discrete)."""
        if not self.spec.continuous:
            return F.cross_entropy(output, actions.long())
        actions = actions.reshape(output.shape[0], self.spec.action_dim)
        if self.spec.action_head == "mixture":
            logits, means, log_stds = self.mixture(output)
            z = (actions[:, None, :] - means) / log_stds.exp()
            # log N(a; mean, std) per component, summed over dimensions (constant dropped)
            component = -0.5 * z.pow(2).sum(-1) - log_stds.sum(-1)
            return -torch.logsumexp(torch.log_softmax(logits, dim=-1) + component, dim=-1).mean()
        if self.spec.action_head != "bins":
            return F.mse_loss(output, actions)
        return F.cross_entropy(output.transpose(1, 2), self.two_hot(actions).transpose(1, 2))

    def mixture(self, output: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The mixture head's output as component logits (batch, K), means and log standard
        deviations (batch, K, action_dim); means in action units (scaled to the bounds)."""
        k, dim = self.spec.action_components, self.spec.action_dim
        logits = output[:, :k]
        means = output[:, k : k + k * dim].reshape(-1, k, dim) * self.action_scale + self.action_bias
        log_stds = output[:, k + k * dim :].reshape(-1, k, dim).clamp(*LOG_STD_RANGE) + self.action_scale.log()
        return logits, means, log_stds

    def quantize(self, actions: np.ndarray) -> np.ndarray:
        """Each action dimension moved to its nearest bin value (bins head)."""
        values = self.bin_values.numpy()
        low, high = values[:, 0], values[:, -1]
        step = (high - low) / (self.spec.action_bins - 1)
        index = np.rint((np.clip(actions, low, high) - low) / step).astype(np.int64)
        return np.take_along_axis(values[None], index[..., None].clip(0, self.spec.action_bins - 1), -1)[..., 0]

    def two_hot(self, actions: torch.Tensor) -> torch.Tensor:
        """(batch, action_dim) actions as (batch, action_dim, bins) targets on the two nearest bins,
        weighted so their mean is the action (clipped to the bounds)."""
        low, high = self.bin_values[:, 0], self.bin_values[:, -1]
        position = (actions.clamp(low, high) - low) / (high - low) * (self.spec.action_bins - 1)
        lower = position.floor().clamp(max=self.spec.action_bins - 2)
        upper_weight = (position - lower).unsqueeze(-1)
        target = torch.zeros((*actions.shape, self.spec.action_bins), dtype=actions.dtype, device=actions.device)
        index = lower.long().unsqueeze(-1)
        target.scatter_(-1, index, 1.0 - upper_weight)
        target.scatter_(-1, index + 1, upper_weight)
        return target

    @torch.no_grad()
    def set_observation_statistics(self, observations: np.ndarray) -> None:
        """Fix the observation normalisation to the mean and standard deviation of `observations`
        (a dimension that does not vary keeps scale 1)."""
        if not self.spec.normalize_observations:
            raise ValueError("this model was built without observation normalisation")
        _set_shift_and_scale(
            self.obs_shift, self.obs_scale, np.asarray(observations, np.float64).reshape(-1, self.spec.obs_dim)
        )

    @torch.no_grad()
    def set_command_statistics(self, desired_returns: np.ndarray, desired_horizons: np.ndarray) -> None:
        """Fix the command features' standardisation to the mean and standard deviation of these
        commands, scaled as the network scales them (a component that does not vary keeps scale 1)."""
        if not self.spec.command_features:
            raise ValueError("this model was built without command features")
        commands = np.concatenate(
            (np.asarray(desired_returns, np.float64), np.asarray(desired_horizons, np.float64).reshape(-1, 1)), axis=1
        ) * self.scaling_factor.numpy().astype(np.float64)
        _set_shift_and_scale(self.command_shift, self.command_scale, commands)

    @torch.no_grad()
    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        """Greedy actions for a batch: the head's greedy action, or the most likely discrete action."""
        out = self(
            torch.as_tensor(observation, dtype=torch.float32),
            torch.as_tensor(desired_return, dtype=torch.float32),
            torch.as_tensor(desired_horizon, dtype=torch.float32).reshape(-1, 1),
        )
        if self.spec.continuous:
            return self.greedy(out).numpy()
        return out.argmax(dim=-1).numpy()


def _set_shift_and_scale(shift: torch.Tensor, scale: torch.Tensor, data: np.ndarray) -> None:
    """Set `shift` and `scale` to the columns' mean and standard deviation (a column that does not
    vary keeps scale 1)."""
    std = data.std(axis=0)
    shift.copy_(torch.as_tensor(data.mean(axis=0), dtype=torch.float32))
    scale.copy_(torch.as_tensor(np.where(std > 1e-6, std, 1.0), dtype=torch.float32))


class ActingPolicy(Protocol):
    """What the rollout generator needs of a policy: greedy batched actions for commands."""

    reward_dim: int
    continuous: bool
    max_return: np.ndarray

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        """Actions for a batch of observations, each conditioned on its command."""
        ...


class Policy:
    """A trained model plus what a rollout needs to use it: the action bounds and max_return.

    The rollout generator, evaluation and the server all act through this one class.
    """

    def __init__(
        self,
        model: PCNModel,
        max_return: np.ndarray,
        action_low: np.ndarray | None,
        action_high: np.ndarray | None,
    ) -> None:
        self.model = model.eval()
        self.max_return = np.asarray(max_return, dtype=np.float32)
        self.action_low = action_low
        self.action_high = action_high
        self.reward_dim = model.spec.reward_dim
        self.continuous = model.spec.continuous

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        """Greedy batched actions, clipped to the bounds (the unbounded head can leave them)."""
        actions = self.model.act(observation, desired_return, desired_horizon)
        if self.continuous and self.action_low is not None and self.action_high is not None:
            actions = np.clip(actions, self.action_low, self.action_high)
        return actions
