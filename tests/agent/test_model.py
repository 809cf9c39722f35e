"""The network: bounded continuous head, buffers that travel with the weights, discrete logits."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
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


def _bins_model(bins: int = 11) -> PCNModel:
    spec = ModelSpec(3, 2, 2, 32, continuous=True, tanh_output=False, action_head="bins", action_bins=bins)
    return PCNModel(spec, np.ones(3), np.array([-1.0, 0.0]), np.array([1.0, 2.0]))


def test_two_hot_targets_average_back_to_the_action() -> None:
    model = _bins_model()
    actions = torch.tensor([[0.13, 1.99], [-1.0, 0.0], [1.0, 2.0], [-3.0, 5.0]])
    target = model.two_hot(actions)
    assert target.shape == (4, 2, 11)
    np.testing.assert_allclose(target.sum(-1).numpy(), 1.0, rtol=1e-6)
    # 0.13 lies 0.65 of the way from bin 5 (0.0) to bin 6 (0.2): two bins, weights 0.35 and 0.65
    np.testing.assert_allclose(target[0, 0, 5:7].numpy(), [0.35, 0.65], rtol=1e-5)
    assert int((target[0, 0] > 0).sum()) == 2
    means = (target * model.bin_values).sum(-1)
    # out-of-bounds actions are clipped to the bounds first
    np.testing.assert_allclose(means.numpy(), [[0.13, 1.99], [-1.0, 0.0], [1.0, 2.0], [-1.0, 2.0]], atol=1e-6)


def test_bins_greedy_is_exact_inside_a_mode_and_picks_one_of_two() -> None:
    model = _bins_model()
    logits = torch.log(model.two_hot(torch.tensor([[0.13, 1.99]])) + 1e-12)
    np.testing.assert_allclose(model.greedy(logits).numpy(), [[0.13, 1.99]], atol=1e-5)
    bimodal = torch.full((1, 2, 11), 1e-6)
    bimodal[0, :, 0], bimodal[0, :, 10] = 0.45, 0.55
    np.testing.assert_allclose(model.greedy(bimodal.log()).numpy(), [[1.0, 2.0]], atol=1e-4)


def test_bins_head_learns_one_of_two_actions_where_mse_learns_their_mean() -> None:
    """Half the episodes pushed -1 and half +1 in the same state for the same command: the
    regression head learns 0, an action no episode took; the bins head acts on one of them."""
    torch.manual_seed(0)
    obs, desired, horizon = torch.ones(256, 3), torch.ones(256, 2), torch.ones(256, 1)
    targets = torch.where(torch.arange(256)[:, None] % 2 == 0, -1.0, 1.0).repeat(1, 2)
    targets[:, 1] = torch.where(targets[:, 0] < 0, 0.0, 2.0)  # second dimension bounds [0, 2]
    low, high = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
    mixture = ModelSpec(3, 2, 2, 32, True, False, action_head="mixture", action_components=3)
    heads = {
        "mse": PCNModel(ModelSpec(3, 2, 2, 32, True, False), np.ones(3), low, high),
        "bins": _bins_model(),
        "mixture": PCNModel(mixture, np.ones(3), low, high),
    }
    greedy = {}
    for name, model in heads.items():
        # The mixture's likelihood is trained slower and longer: at 1e-2 its likeliest component sat
        # off both modes after 1,000 steps on 5 of 8 seeds (and after 3,000 on 4), which seed 0 turned
        # into a failure on one CPU and not another; at 3e-3 for 3,000 steps all 8 were within 0.005.
        optimiser = torch.optim.Adam(model.parameters(), lr=3e-3 if name == "mixture" else 1e-2)
        for _ in range(3000 if name == "mixture" else 300):
            loss = model.loss(model(obs, desired, horizon), targets)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        greedy[name] = model.act(obs[:1].numpy(), desired[:1].numpy(), horizon[:1, 0].numpy())[0]
    np.testing.assert_allclose(greedy["mse"], [0.0, 1.0], atol=0.05)
    # each dimension commits to one of its two actions (dimensions are modelled independently, so
    # the pair need not be one an episode took: the mixture head models them jointly)
    assert min(abs(greedy["bins"][0] + 1.0), abs(greedy["bins"][0] - 1.0)) < 0.02
    assert min(abs(greedy["bins"][1] - 0.0), abs(greedy["bins"][1] - 2.0)) < 0.02
    # the mixture keeps a mode's dimensions together: one of the two pairs episodes took
    pairs = [np.array([-1.0, 0.0]), np.array([1.0, 2.0])]
    assert min(float(np.abs(greedy["mixture"] - pair).max()) for pair in pairs) < 0.05


def test_bins_spec_is_checked() -> None:
    import pytest

    with pytest.raises(ValueError, match="action_bins"):
        ModelSpec(3, 2, 2, 8, True, False, action_head="bins", action_bins=1)
    with pytest.raises(ValueError, match="tanh_output"):
        ModelSpec(3, 2, 2, 8, True, True, action_head="bins", action_bins=11)
    with pytest.raises(ValueError, match="action_components"):
        ModelSpec(3, 2, 2, 8, True, False, action_head="mixture", action_components=0)
    with pytest.raises(ValueError, match="continuous"):
        ModelSpec(3, 2, 2, 8, False, False, action_head="bins", action_bins=11)
    with pytest.raises(ValueError, match="finite action bounds"):
        PCNModel(ModelSpec(3, 2, 2, 8, True, False, action_head="bins", action_bins=11), np.ones(3))


def _composed(model: PCNModel, observation: torch.Tensor, returns: torch.Tensor, horizon: torch.Tensor) -> torch.Tensor:
    """The network as its modules compose it (embeddings, fused by product, then the head), before
    any head-specific transform: what `forward`'s spelled-out layers must equal."""
    command = torch.cat((returns, horizon), dim=-1) * model.scaling_factor
    if model.spec.command_features:
        projected = (command - model.command_shift) / model.command_scale @ model.command_frequencies
        command = torch.cat((torch.sin(projected), torch.cos(projected)), dim=-1)
    if model.spec.normalize_observations:
        observation = (observation - model.obs_shift) / model.obs_scale
    return model.head(model.state_embedding(observation) * model.command_embedding(command))


@pytest.mark.parametrize(
    ("head", "bins", "normalize", "features"),
    [("mse", 0, False, 0), ("bins", 5, True, 0), ("mixture", 0, False, 0), ("bins", 5, False, 7)],
)
def test_forward_equals_its_modules_composed_in_values_and_gradients(
    head: str, bins: int, normalize: bool, features: int
) -> None:
    spec = ModelSpec(
        obs_dim=6,
        action_dim=2,
        reward_dim=3,
        hidden_dim=32,
        continuous=True,
        tanh_output=False,
        action_head=head,
        action_bins=bins,
        action_components=3 if head == "mixture" else 0,
        normalize_observations=normalize,
        command_features=features,
        command_feature_scale=2.0 if features else 0.0,
    )
    torch.manual_seed(1)
    model = PCNModel(spec, np.array([0.1, 0.2, 0.3, 0.05]), -np.ones(2, np.float32), np.ones(2, np.float32))
    if normalize:
        model.obs_shift.uniform_(-1.0, 1.0)
        model.obs_scale.uniform_(0.5, 2.0)
    if features:
        model.command_shift.uniform_(-1.0, 1.0)
        model.command_scale.uniform_(0.5, 2.0)
    inputs = (torch.randn(64, 6), torch.randn(64, 3) * 10, torch.rand(64, 1) * 100)
    weights = torch.randn(64, spec.output_dim)

    def run(network: Callable[..., torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        model.zero_grad(set_to_none=True)
        out = network(*inputs).reshape(64, -1)
        (out * weights).sum().backward()
        return out.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    out, grads = run(model)
    expected, expected_grads = run(lambda *x: _composed(model, *x))
    assert torch.equal(out, expected)
    assert len(grads) == 8 and all(g.abs().sum() > 0 for g in grads)  # every layer got a gradient
    assert all(torch.equal(g, e) for g, e in zip(grads, expected_grads, strict=True))
    with torch.inference_mode():
        assert torch.equal(model(*inputs).reshape(64, -1), expected)


def _feature_model(frequencies: list[list[float]], hidden: int = 2) -> PCNModel:
    """An mse model whose command features are given and whose layers pass the command embedding
    through: state embedding 1 (saturated sigmoid), identity hidden and output layers."""
    spec = ModelSpec(
        obs_dim=1,
        action_dim=hidden,
        reward_dim=1,
        hidden_dim=hidden,
        continuous=True,
        tanh_output=False,
        command_features=len(frequencies[0]),
        command_feature_scale=1.0,
    )
    model = PCNModel(spec, np.array([1.0, 1.0]))
    with torch.no_grad():
        model.command_frequencies.copy_(torch.tensor(frequencies))
        model.state_embedding[0].weight.zero_()
        model.state_embedding[0].bias.fill_(100.0)
        for layer in (model.command_embedding[0], model.head[0], model.head[2]):
            layer.weight.copy_(torch.eye(hidden, layer.in_features))
            layer.bias.zero_()
    return model


def test_command_features_are_sin_and_cos_of_the_standardised_command_projected() -> None:
    # one feature of frequency pi/2 on the return, none on the horizon: the embedding's input is
    # (sin, cos) of pi/2 times the standardised return, whatever the horizon
    model = _feature_model([[np.pi / 2], [0.0]])
    sigmoid = 1.0 / (1.0 + np.exp(-1.0))
    with torch.no_grad():
        at_one = model(torch.zeros(1, 1), torch.tensor([[1.0]]), torch.tensor([[7.0]]))
        at_zero = model(torch.zeros(1, 1), torch.tensor([[0.0]]), torch.tensor([[300.0]]))
        model.command_shift.copy_(torch.tensor([3.0, 0.0]))
        model.command_scale.copy_(torch.tensor([2.0, 1.0]))
        shifted = model(torch.zeros(1, 1), torch.tensor([[5.0]]), torch.tensor([[1.0]]))  # (5 - 3) / 2 = 1
    np.testing.assert_allclose(at_one.numpy(), [[sigmoid, 0.5]], atol=1e-6)  # sin 1 -> 1, cos -> 0
    np.testing.assert_allclose(at_zero.numpy(), [[0.5, sigmoid]], atol=1e-6)  # sin 0 -> 0, cos -> 1
    np.testing.assert_allclose(shifted.numpy(), at_one.numpy(), atol=1e-6)


def test_command_statistics_are_the_scaled_commands_mean_and_spread() -> None:
    spec = ModelSpec(2, 1, 2, 8, True, False, command_features=4, command_feature_scale=3.0)
    model = PCNModel(spec, np.array([0.1, 1.0, 0.01]))
    returns = np.array([[10.0, 5.0], [30.0, 5.0]])
    model.set_command_statistics(returns, np.array([100.0, 300.0]))
    np.testing.assert_allclose(model.command_shift.numpy(), [2.0, 5.0, 2.0], rtol=1e-6)
    # the second objective never varies: it is shifted, not divided by a zero spread
    np.testing.assert_allclose(model.command_scale.numpy(), [1.0, 1.0, 1.0], rtol=1e-6)
    model.set_command_statistics(np.array([[0.0, 0.0], [40.0, 2.0]]), np.array([0.0, 400.0]))
    np.testing.assert_allclose(model.command_scale.numpy(), [2.0, 1.0, 2.0], rtol=1e-6)
    assert model.command_frequencies.shape == (3, 4)
    assert model.command_embedding[0].in_features == 8  # sin and cos of 4 projections
    with pytest.raises(ValueError, match="without command features"):
        PCNModel(ModelSpec(2, 1, 2, 8, True, False), np.ones(3)).set_command_statistics(returns, np.ones(2))


def test_command_features_frequencies_follow_the_seed() -> None:
    spec = ModelSpec(2, 1, 2, 8, True, False, command_features=16, command_feature_scale=3.0)
    a, b, c = (PCNModel(spec, np.ones(3), feature_seed=seed) for seed in (0, 0, 1))
    assert torch.equal(a.command_frequencies, b.command_frequencies)
    assert not torch.equal(a.command_frequencies, c.command_frequencies)
    # drawn N(0, scale^2): 48 draws of standard deviation 3
    assert 2.0 < float(a.command_frequencies.std()) < 4.0


def test_command_features_spec_is_checked() -> None:
    with pytest.raises(ValueError, match="command_features must be in"):
        ModelSpec(2, 1, 2, 8, True, False, command_features=-1)
    with pytest.raises(ValueError, match="command_feature_scale must be in"):
        ModelSpec(2, 1, 2, 8, True, False, command_features=4, command_feature_scale=0.0)
    with pytest.raises(ValueError, match="command_feature_scale must be in"):
        ModelSpec(2, 1, 2, 8, True, False, command_features=4, command_feature_scale=float("nan"))
    with pytest.raises(ValueError, match="only for command_features > 0"):
        ModelSpec(2, 1, 2, 8, True, False, command_feature_scale=3.0)


def _fit_close_commands(features: int, updates: int = 200) -> int:
    """Sixteen commands 0.02 apart (scaled), all from one observation, each asking a different one of
    four bins: how many the greedy head gets right after `updates` Adam steps on them."""
    spec = ModelSpec(
        obs_dim=3,
        action_dim=1,
        reward_dim=2,
        hidden_dim=64,
        continuous=True,
        tanh_output=False,
        action_head="bins",
        action_bins=4,
        quantized=True,
        command_features=features,
        command_feature_scale=3.0 if features else 0.0,
    )
    torch.manual_seed(0)
    model = PCNModel(spec, np.array([0.01, 0.01, 0.001]), -np.ones(1, np.float32), np.ones(1, np.float32))
    returns = np.column_stack([100.0 + 2.0 * np.arange(16), np.full(16, 50.0)]).astype(np.float32)
    horizons = np.full(16, 200.0, np.float32)
    if features:
        model.set_command_statistics(returns, horizons)
    targets = torch.as_tensor(model.bin_values[0][torch.arange(16) % 4].reshape(-1, 1))
    obs = torch.zeros(16, 3)
    r, h = torch.as_tensor(returns), torch.as_tensor(horizons).reshape(-1, 1)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    for _ in range(updates):
        loss = model.loss(model(obs, r, h), targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return int((model.greedy(model(obs, r, h)) == targets).sum())


def test_command_features_tell_apart_commands_the_linear_embedding_blurs() -> None:
    # the deterministic lander's front in small: one start state, commands a few hundredths apart in
    # the network's input, each its own episode's action; the features separate them, the linear
    # embedding of the thesis, given the same steps, does not
    assert _fit_close_commands(features=32) == 16
    assert _fit_close_commands(features=0) <= 8
