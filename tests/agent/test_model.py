"""The network: bounded continuous head, buffers that travel with the weights, discrete logits."""

from __future__ import annotations

import numpy as np
import torch

from agent.model import ModelSpec, PCNModel


def test_tanh_head_stays_in_bounds_for_extreme_inputs() -> None:
    spec = ModelSpec(obs_dim=3, action_dim=2, reward_dim=2, hidden_dim=16, continuous=True, tanh_output=True)
    model = PCNModel(spec, np.ones(3), np.array([-2.0, 0.0]), np.array([2.0, 1.0]))
    torch.manual_seed(0)
    with torch.no_grad():
        for p in model.head.parameters():
            p.mul_(100.0)  # saturate the tanh
        out = model(torch.randn(256, 3) * 100, torch.randn(256, 2) * 100, torch.rand(256, 1) * 100)
    assert out.shape == (256, 2)
    assert torch.all(out[:, 0] >= -2) and torch.all(out[:, 0] <= 2)
    assert torch.all(out[:, 1] >= 0) and torch.all(out[:, 1] <= 1)
    assert out[:, 0].min() < -1.9 and out[:, 0].max() > 1.9  # the whole range is reachable


def test_unbounded_head_is_linear_and_can_leave_bounds() -> None:
    spec = ModelSpec(3, 1, 2, 16, continuous=True, tanh_output=False)
    model = PCNModel(spec, np.ones(3), np.array([0.0]), np.array([1.0]))
    with torch.no_grad():
        model.head[-1].bias.fill_(5.0)
        model.head[-1].weight.zero_()
        out = model(torch.zeros(1, 3), torch.zeros(1, 2), torch.ones(1, 1))
    assert out.item() == 5.0


def test_scaling_factor_and_bounds_are_saved_buffers() -> None:
    spec = ModelSpec(3, 1, 2, 8, True, True)
    state = PCNModel(spec, np.array([0.5, 0.25, 0.1]), np.array([0.0]), np.array([1.0])).state_dict()
    np.testing.assert_allclose(state["scaling_factor"].numpy(), [0.5, 0.25, 0.1])
    np.testing.assert_allclose(state["action_scale"].numpy(), [0.5])
    np.testing.assert_allclose(state["action_bias"].numpy(), [0.5])


def test_command_is_scaled_before_embedding() -> None:
    spec = ModelSpec(2, 1, 2, 8, True, False)
    torch.manual_seed(0)
    a = PCNModel(spec, np.array([1.0, 1.0, 1.0]))
    b = PCNModel(spec, np.array([0.5, 0.5, 0.5]))
    b.load_state_dict({**a.state_dict(), "scaling_factor": torch.tensor([0.5, 0.5, 0.5])})
    obs = torch.ones(1, 2)
    # b sees half the command: equal outputs need b's command doubled
    np.testing.assert_allclose(
        a(obs, torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0]])).detach().numpy(),
        b(obs, torch.tensor([[2.0, 4.0]]), torch.tensor([[6.0]])).detach().numpy(),
        rtol=1e-6,
    )


def test_discrete_head_acts_by_argmax() -> None:
    spec = ModelSpec(2, 4, 2, 8, continuous=False, tanh_output=False)
    model = PCNModel(spec, np.ones(3))
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.copy_(torch.tensor([0.0, 3.0, 1.0, 2.0]))
    actions = model.act(np.zeros((5, 2), np.float32), np.zeros((5, 2), np.float32), np.ones(5, np.float32))
    assert actions.tolist() == [1, 1, 1, 1, 1]
