"""Adam as one call of torch's fused CPU kernel, without `torch.optim`'s machinery.

`torch.optim.Adam` imports `torch._dynamo` when its first parameter group is added (about 1.4 s of
every process that trains, measured on torch 2.13) and runs hooks, profiler records and dtype
grouping around each step. For the few small tensors of a PCN network those are a large part of
an update. `FusedAdam` keeps the same state and calls the same kernel (`torch._fused_adam_`, what
`torch.optim.Adam(fused=True)` calls), so its steps are the same numbers; it has only what the
trainer uses: `step` and `zero_grad`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch


def scheduled_learning_rate(
    base: float, step: int, total: int, schedule: str = "constant", decay_start: float = 0.5, final: float = 0.1
) -> float:
    """The learning rate at environment step `step` of a `total`-step budget: `base` until
    `decay_start * total`, then falling ("linear" or "cosine") to `final * base` at `total` and staying
    there. "constant" is `base` throughout."""
    if schedule == "constant" or total <= 0:
        return base
    if schedule not in ("linear", "cosine"):
        raise ValueError(f"unknown learning rate schedule {schedule!r}")
    start = decay_start * total
    progress = min(max((step - start) / max(total - start, 1e-9), 0.0), 1.0)
    fall = progress if schedule == "linear" else 0.5 * (1.0 - math.cos(math.pi * progress))
    return base * (1.0 - (1.0 - final) * fall)


class FusedAdam:
    """Adam (Kingma and Ba, 2015) with L2 weight decay added to the gradient, as `torch.optim.Adam`."""

    def __init__(
        self,
        params: Iterable[torch.Tensor],
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        self.params = [p for p in params if p.requires_grad]
        if not self.params:
            raise ValueError("FusedAdam got no parameters that require a gradient")
        if any(p.device.type != "cpu" or p.dtype != torch.float32 for p in self.params):
            raise ValueError("FusedAdam is for float32 parameters on the CPU")
        self.lr, (self.beta1, self.beta2), self.eps, self.weight_decay = lr, betas, eps, weight_decay
        self.exp_avgs = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.exp_avg_sqs = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        # one step count per parameter, a float32 scalar tensor as the fused kernel reads it
        self.steps = [torch.zeros((), dtype=torch.float32) for _ in self.params]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient (the others keep their state)."""
        chosen = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not chosen:
            return
        params = [self.params[i] for i in chosen]
        grads = [p.grad for p in params]
        steps = [self.steps[i] for i in chosen]
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(
            params,
            grads,  # type: ignore[arg-type]
            [self.exp_avgs[i] for i in chosen],
            [self.exp_avg_sqs[i] for i in chosen],
            [],
            steps,
            amsgrad=False,
            lr=self.lr,
            beta1=self.beta1,
            beta2=self.beta2,
            weight_decay=self.weight_decay,
            eps=self.eps,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )
