"""The network's shapes, its loss's padding mask, and the backbone's torchvision compatibility."""

import pytest
import torch
from policy_support import tiny_config

from biact_drake.policy.act import ACT, DecoderLayer, action_loss_weights, chunk_loss, sine_position_2d
from biact_drake.policy.backbone import ResNet18Backbone


@pytest.fixture(autouse=True)
def seeded(torch_single_thread):
    torch.manual_seed(0)


@pytest.mark.parametrize("use_force, dim", [(True, 15), (False, 10)])
def test_shapes_of_both_variants(use_force, dim):
    config = tiny_config(use_force=use_force)
    assert config.state_dim == dim
    model = ACT(config)
    batch, k = 3, config.chunk_size
    state = torch.randn(batch, dim)
    images = torch.rand(batch, 2, 3, config.image_height, config.image_width)
    actions = torch.randn(batch, k, dim)
    is_pad = torch.zeros(batch, k, dtype=torch.bool)
    chunk, mu, logvar, done = model(state, images, actions, is_pad)
    assert chunk.shape == (batch, k, dim) and done is None  # no done head by default, as in ACT
    assert mu.shape == logvar.shape == (batch, config.latent_dim)
    model.eval()
    chunk, mu, logvar, _ = model(state[:1], images[:1])
    assert chunk.shape == (1, k, dim) and mu is None and logvar is None
    with_done = ACT(tiny_config(use_force=use_force, done_seconds=0.5))
    assert with_done(state, images, actions, is_pad)[3].shape == (batch, k)


def test_the_decoder_layer_count_is_real():
    # ACT builds 7 decoder layers and reads only the first one's output; here every layer shapes the chunk.
    config = tiny_config(decoder_layers=3)
    model = ACT(config)
    assert len(model.decoder) == 3
    chunk, _, _, _ = model(torch.randn(2, 15), torch.rand(2, 2, 3, *config.image_size))
    chunk.square().sum().backward()
    for layer in model.decoder:
        assert layer.linear2.weight.grad.abs().sum() > 0


def test_first_decoder_layer_shortcut_equals_a_zero_input():
    layer = DecoderLayer(32, 4, 64, dropout=0.0).eval()
    torch.nn.init.normal_(layer.self_attn.in_proj_bias)
    torch.nn.init.normal_(layer.self_attn.out_proj.bias)
    query_pos, memory, memory_pos = torch.randn(1, 10, 32), torch.randn(3, 7, 32), torch.randn(1, 7, 32)
    shortcut = layer(None, query_pos, memory, memory_pos)
    full = layer(torch.zeros(3, 10, 32), query_pos, memory, memory_pos)
    torch.testing.assert_close(shortcut, full, atol=1e-5, rtol=1e-5)


def test_the_cameras_share_one_backbone():
    model = ACT(tiny_config())
    assert sum(isinstance(m, ResNet18Backbone) for m in model.modules()) == 1


def test_padded_steps_are_masked_out_of_the_loss():
    predicted = torch.randn(2, 5, 3)
    target = torch.randn(2, 5, 3)
    is_pad = torch.tensor([[False, False, False, True, True], [False] * 5])
    loss, parts = chunk_loss(predicted, target, is_pad, None, None, kl_weight=10.0)
    valid = ~is_pad
    expected = (predicted - target).abs()[valid].mean()
    torch.testing.assert_close(loss, expected)
    assert parts["kl"] == 0.0
    # Whatever the padded steps hold (even NaN) changes neither the loss nor its gradient.
    garbage = target.clone()
    garbage[0, 3:] = torch.tensor([1e6, float("nan"), -3.0])
    predicted.requires_grad_(True)
    loss2, _ = chunk_loss(predicted, garbage, is_pad, None, None, kl_weight=10.0)
    torch.testing.assert_close(loss2, expected)
    loss2.backward()
    assert torch.all(predicted.grad[0, 3:] == 0)


def test_force_loss_weight_scales_the_torque_outputs_only():
    bi_act = action_loss_weights(tiny_config(use_force=True, force_loss_weight=0.2))
    torch.testing.assert_close(bi_act, torch.tensor([1.0] * 10 + [0.2] * 5))
    # w/o force has no τ outputs: its weights are all 1 whatever the field says.
    torch.testing.assert_close(action_loss_weights(tiny_config(use_force=False, force_loss_weight=0.2)), torch.ones(10))

    predicted = torch.randn(2, 4, 15, requires_grad=True)
    target = torch.randn(2, 4, 15)
    is_pad = torch.tensor([[False, False, True, True], [False] * 4])
    loss, parts = chunk_loss(predicted, target, is_pad, None, None, kl_weight=10.0, dim_weights=bi_act)
    error = (predicted - target).abs()[~is_pad]  # (valid steps, 15)
    torch.testing.assert_close(loss, (error * bi_act).sum() / (len(error) * bi_act.sum()))
    assert parts["l1"] == pytest.approx(loss.item())
    # A τ element's gradient is 0.2 of a θ element's; weights of 1 give the unweighted mean.
    loss.backward()
    grad = predicted.grad[1, 0].abs()
    torch.testing.assert_close(grad[10:], 0.2 * grad[:10].mean().expand(5))
    plain, _ = chunk_loss(predicted, target, is_pad, None, None, 10.0, dim_weights=torch.ones(15))
    torch.testing.assert_close(plain, error.mean())


def test_kl_term_is_summed_over_latents_and_weighted():
    mu = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    logvar = torch.zeros(2, 2)
    x = torch.zeros(2, 1, 1)
    loss, parts = chunk_loss(x, x, torch.zeros(2, 1, dtype=torch.bool), mu, logvar, kl_weight=3.0)
    # KL(N(μ, 1) ‖ N(0, 1)) = μ²/2 per dimension: 0.5 and 2.0, mean over the batch 1.25.
    assert parts["kl"] == pytest.approx(1.25)
    assert loss.item() == pytest.approx(3.75)


def test_backbone_output_size():
    backbone = ResNet18Backbone(width=8)
    features = backbone(torch.rand(2, 3, 96, 128))
    assert features.shape == (2, 64, 3, 4)


def test_backbone_loads_a_local_torchvision_resnet18_state_dict(tmp_path):
    # Build a state_dict with torchvision's resnet18 key names (BatchNorm with num_batches_tracked, fc).
    source = ResNet18Backbone(width=64, norm="frozen_batchnorm")
    state = {k: torch.randn_like(v) if v.is_floating_point() else v for k, v in source.state_dict().items()}
    for key in [k for k in state if k.endswith("running_var")]:
        state[key] = state[key].abs() + 0.5
        state[key.replace("running_var", "num_batches_tracked")] = torch.tensor(100)
    state["fc.weight"], state["fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
    for key in (
        "conv1.weight",
        "bn1.running_mean",
        "layer1.0.conv2.weight",
        "layer2.0.downsample.0.weight",
        "layer2.0.downsample.1.running_var",
        "layer4.1.bn2.bias",
        "layer3.0.bn1.num_batches_tracked",
    ):
        assert key in state, key  # torchvision's names
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)

    config = tiny_config(backbone_width=64, backbone_norm="frozen_batchnorm", backbone_weights=str(path))
    model = ACT(config)
    torch.testing.assert_close(model.backbone.layer3[1].conv1.weight, state["layer3.1.conv1.weight"])
    torch.testing.assert_close(
        model.backbone.layer2[0].downsample[1].running_var, state["layer2.0.downsample.1.running_var"]
    )

    with pytest.raises(ValueError, match="not a torchvision resnet18"):
        ResNet18Backbone(width=64, norm="frozen_batchnorm").load_torchvision_weights(
            _write(tmp_path, {"foo": torch.ones(1)})
        )
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        ResNet18Backbone(width=64).load_torchvision_weights(tmp_path / "absent.pth")


def _write(tmp_path, state):
    path = tmp_path / "foreign.pth"
    torch.save(state, path)
    return path


def test_sine_position_embedding():
    pos = sine_position_2d(3, 4, 16)
    assert pos.shape == (3, 4, 16)
    assert pos.abs().max() <= 1.0
    # Distinct positions get distinct embeddings.
    assert torch.unique(pos.reshape(12, 16), dim=0).shape[0] == 12
