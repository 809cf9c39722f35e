"""The lean fused Adam: the same steps as torch's Adam, without torch.optim's imports."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from agent.optim import FusedAdam


def _network(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.ReLU(), torch.nn.Linear(16, 3))


def _train(net: torch.nn.Module, optimizer: object, steps: int = 25) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(1)
    for _ in range(steps):
        x = torch.randn(32, 5, generator=generator)
        loss = (net(x) - x[:, :3]).pow(2).mean()
        optimizer.zero_grad(set_to_none=True)  # type: ignore[attr-defined]
        loss.backward()
        optimizer.step()  # type: ignore[attr-defined]
    return [p.detach().clone() for p in net.parameters()]


@pytest.mark.parametrize("weight_decay", [0.0, 1e-2])
def test_the_same_weights_as_torch_adam_step_for_step(weight_decay: float) -> None:
    settings = {"lr": 3e-3, "weight_decay": weight_decay}
    ours = _train(net := _network(0), FusedAdam(net.parameters(), **settings))
    fused = _train(net := _network(0), torch.optim.Adam(net.parameters(), **settings, fused=True))
    plain = _train(net := _network(0), torch.optim.Adam(net.parameters(), **settings))
    start = [p.detach() for p in _network(0).parameters()]
    for a, b, c, s in zip(ours, fused, plain, start, strict=True):
        assert torch.equal(a, b)  # the same kernel on the same state
        torch.testing.assert_close(a, c, rtol=1e-5, atol=1e-6)  # the reference implementation
        assert not torch.allclose(a, s)  # and it did train


def test_a_parameter_without_a_gradient_is_left_alone() -> None:
    net = _network(0)
    optimizer = FusedAdam(net.parameters(), lr=1e-2)
    frozen = net[2].bias.detach().clone()
    net(torch.ones(2, 5))[:, :0].sum()  # no gradient reaches anything
    loss = net[0](torch.ones(2, 5)).sum()  # gradients for the first layer only
    loss.backward()
    optimizer.step()
    assert torch.equal(net[2].bias, frozen)
    assert float(optimizer.steps[0]) == 1.0 and float(optimizer.steps[3]) == 0.0


def test_creating_and_stepping_it_does_not_import_dynamo() -> None:
    code = (
        "import sys, torch\n"
        "from agent.optim import FusedAdam\n"
        "net = torch.nn.Linear(3, 2)\n"
        "opt = FusedAdam(net.parameters())\n"
        "net(torch.ones(1, 3)).sum().backward()\n"
        "opt.step()\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_learning_rate_schedules_on_hand_computed_steps() -> None:
    from agent.optim import scheduled_learning_rate as rate

    assert rate(0.01, 999, 1000) == 0.01  # constant
    # linear from step 500 of 1000 down to a tenth: 0.01 until 500, 0.0055 at 750, 0.001 at 1000 and after
    assert rate(0.01, 500, 1000, "linear", 0.5, 0.1) == pytest.approx(0.01)
    assert rate(0.01, 250, 1000, "linear", 0.5, 0.1) == pytest.approx(0.01)
    assert rate(0.01, 750, 1000, "linear", 0.5, 0.1) == pytest.approx(0.0055)
    assert rate(0.01, 1000, 1000, "linear", 0.5, 0.1) == pytest.approx(0.001)
    assert rate(0.01, 1300, 1000, "linear", 0.5, 0.1) == pytest.approx(0.001)
    # cosine from the start to zero: half-way is half the rate, a quarter of the way 1 - (1 - cos(pi/4)) / 2
    assert rate(0.02, 500, 1000, "cosine", 0.0, 0.0) == pytest.approx(0.01)
    assert rate(0.02, 250, 1000, "cosine", 0.0, 0.0) == pytest.approx(0.02 * (1 + 2**-0.5) / 2)
    with pytest.raises(ValueError, match="unknown learning rate schedule"):
        rate(0.01, 0, 1000, "step")
