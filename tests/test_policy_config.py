"""The policy config: shipped files, validation, YAML loading."""

import pytest

from biact_drake.policy.config import PolicyConfig, PolicyConfigError, load_policy_config


def test_shipped_configs():
    paper = load_policy_config("paper")
    assert (paper.image_height, paper.image_width) == (360, 640)
    assert (paper.hidden_dim, paper.ffn_dim, paper.chunk_size) == (512, 3200, 100)
    assert paper.state_dim == 15
    cpu = load_policy_config("cpu")
    assert cpu.hidden_dim == 256 and cpu.image_height * cpu.image_width < paper.image_height * paper.image_width
    assert cpu.backbone_width < paper.backbone_width
    # Both choose best.pt on every 5th held-out sample with z = 0; a bare config keeps ACT's rule.
    for shipped in (paper, cpu):
        assert (shipped.val_stride, shipped.val_latent) == (5, "prior")
    assert (PolicyConfig().val_stride, PolicyConfig().val_latent) == (0, "posterior")


def test_variant_is_chosen_by_config():
    assert PolicyConfig(use_force=False).state_dim == 10
    assert load_policy_config(data="use_force: false").state_dim == 10


def test_yaml_file_and_unknown_keys(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("chunk_size: 20\nhidden_dim: 128\n")
    config = load_policy_config(path)
    assert config.chunk_size == 20 and config.hidden_dim == 128 and config.ffn_dim == PolicyConfig().ffn_dim
    with pytest.raises(PolicyConfigError, match="chunk_sz"):
        load_policy_config(data="chunk_sz: 20")
    with pytest.raises(FileNotFoundError, match="neither"):
        load_policy_config(tmp_path / "absent.yaml")


def test_a_config_based_on_another_states_only_what_differs(tmp_path):
    import dataclasses as dc

    cpu = load_policy_config("cpu")
    recipe = tmp_path / "colour.yaml"
    recipe.write_text("base: cpu\naugment_color: 0.3\naugment_force_noise: 0.5\n")
    assert load_policy_config(recipe) == dc.replace(cpu, augment_color=0.3, augment_force_noise=0.5)
    # A file base is found beside the file naming it, and may itself have a base.
    (tmp_path / "sub").mkdir()
    child = tmp_path / "sub" / "seed1.yaml"
    child.write_text("base: ../colour.yaml\nseed: 1\n")
    assert load_policy_config(child) == dc.replace(cpu, augment_color=0.3, augment_force_noise=0.5, seed=1)
    assert load_policy_config(data="base: paper\nsteps: 5").image_width == 640
    # What the base's fields must satisfy is checked on the result, and unknown keys stay errors.
    with pytest.raises(PolicyConfigError, match="num_heads"):
        load_policy_config(data="base: cpu\nhidden_dim: 100")
    with pytest.raises(PolicyConfigError, match="chunk_sz"):
        load_policy_config(data="base: cpu\nchunk_sz: 20")
    with pytest.raises(FileNotFoundError, match="absent.yaml"):
        load_policy_config(data="base: absent.yaml")
    with pytest.raises(PolicyConfigError, match="base must name a config"):
        load_policy_config(data="base: 3")
    loop = tmp_path / "loop.yaml"
    loop.write_text("base: loop.yaml\n")
    with pytest.raises(PolicyConfigError, match="a cycle"):
        load_policy_config(loop)


@pytest.mark.parametrize(
    "fields, message",
    [
        (dict(chunk_size=0), "chunk_size"),
        (dict(hidden_dim=100, num_heads=8), "divisible"),
        (dict(image_height=16), "32×32"),
        (dict(cameras=["wrist"]), "recorded cameras"),
        (dict(cameras=[]), "non-empty"),
        (dict(backbone_norm="batch"), "backbone_norm"),
        (dict(backbone_norm="frozen_batchnorm"), "needs backbone_weights"),
        (dict(backbone_weights="r18.pth", backbone_width=32, backbone_norm="frozen_batchnorm"), "width 64"),
        (dict(lr=0.0), "lr"),
        (dict(dropout=1.5), "dropout"),
        (dict(done_seconds=-0.5), "done_seconds"),
        (dict(done_seconds=0.5, done_loss_weight=0.0), "done_loss_weight"),
        (dict(std_floor=0.0), "std_floor"),
        (dict(kl_weight=float("nan")), "kl_weight"),
        (dict(force_loss_weight=0.0), "force_loss_weight"),
        (dict(force_loss_weight=-1.0), "force_loss_weight"),
        (dict(val_stride=-1), "val_stride"),
        (dict(val_stride=2.5), "val_stride"),
        (dict(val_latent="zero"), "val_latent"),
    ],
)
def test_invalid_values_are_rejected(fields, message):
    with pytest.raises(PolicyConfigError, match=message):
        PolicyConfig(**fields)


def test_yaml_values_are_validated_after_loading():
    # The YAML loader assigns fields after __init__; load_policy_config validates again.
    with pytest.raises(PolicyConfigError, match="num_heads"):
        load_policy_config(data="hidden_dim: 100")


def test_round_trip_through_a_dict():
    config = load_policy_config("cpu")
    assert PolicyConfig.from_dict(config.to_dict()) == config
    with pytest.raises(PolicyConfigError, match="unknown"):
        PolicyConfig.from_dict({**config.to_dict(), "extra": 1})
