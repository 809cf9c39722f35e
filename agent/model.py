"""The PCN network: a state embedding times a command embedding, then an MLP head.

The command is (desired return, desired horizon) multiplied by a per-objective scaling factor
(thesis appendix A.3). The continuous head regresses one action vector; where the action space has
finite bounds it is squashed by tanh and rescaled to them. The discrete head returns logits.
Scaling factor and bounds are buffers, so they travel with the weights in the checkpoint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class ModelSpec:
    """The constructor arguments of `PCNModel`; saved in checkpoint.json to rebuild the network."""

    obs_dim: int
    action_dim: int
    reward_dim: int
    hidden_dim: int
    continuous: bool
    tanh_output: bool

    def to_dict(self) -> dict[str, int | bool]:
        return asdict(self)


class PCNModel(nn.Module):
    """Maps (observation, desired return, desired horizon) to an action (continuous) or logits."""

    scaling_factor: torch.Tensor
    action_scale: torch.Tensor
    action_bias: torch.Tensor

    def __init__(
        self,
        spec: ModelSpec,
        scaling_factor: np.ndarray,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
    ) -> None:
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

        hidden = spec.hidden_dim
        self.state_embedding = nn.Sequential(nn.Linear(spec.obs_dim, hidden), nn.Sigmoid())
        self.command_embedding = nn.Sequential(nn.Linear(spec.reward_dim + 1, hidden), nn.Sigmoid())
        self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, spec.action_dim))

    def forward(
        self, observation: torch.Tensor, desired_return: torch.Tensor, desired_horizon: torch.Tensor
    ) -> torch.Tensor:
        """Batched forward pass; `desired_horizon` has shape (batch, 1)."""
        command = torch.cat((desired_return, desired_horizon), dim=-1) * self.scaling_factor
        fused = self.state_embedding(observation) * self.command_embedding(command)
        out = self.head(fused)
        if self.spec.continuous and self.spec.tanh_output:
            out = torch.tanh(out) * self.action_scale + self.action_bias
        return out

    @torch.no_grad()
    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        """Greedy actions for a batch: the regressed action, or the most likely discrete action."""
        out = self(
            torch.as_tensor(observation, dtype=torch.float32),
            torch.as_tensor(desired_return, dtype=torch.float32),
            torch.as_tensor(desired_horizon, dtype=torch.float32).reshape(-1, 1),
        )
        if self.spec.continuous:
            return out.numpy()
        return out.argmax(dim=-1).numpy()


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
