# Bi-ACT at the paper's sizes (ACT, Zhao et al. 2023, with force): 360×640 images, hidden 512,
# ffn 3200, k = 100. Far too slow to train on a CPU (≈ 3 s per step at 180×320 on 2 cores); meant
# for a GPU. Fields not named here take the defaults documented in biact_drake/policy/config.py.
use_force: true
cameras: [gripper, overhead]
image_height: 360
image_width: 640
chunk_size: 100
hidden_dim: 512
ffn_dim: 3200
num_heads: 8
encoder_layers: 4
# ACT configures 7 decoder layers and reads the first; one real layer is what it effectively trains.
decoder_layers: 1
vae_encoder_layers: 4
latent_dim: 32
dropout: 0.1
# torchvision resnet18 width. ACT starts from ImageNet weights with frozen BatchNorm: to match it,
# set backbone_weights to a local torchvision resnet18 state_dict file and backbone_norm to
# frozen_batchnorm. Without such a file the backbone trains from scratch with GroupNorm.
backbone_width: 64
backbone_norm: group
backbone_weights: null
kl_weight: 10.0
lr: 1.0e-5
backbone_lr: 1.0e-5
weight_decay: 1.0e-4
batch_size: 8
steps: 20000
seed: 0
val_fraction: 0.1
val_every: 1000
# Validate on every 5th held-out sample with z = 0, as the policy runs (not on a few random
# batches with the posterior, ACT's way): the checkpoint it picks is best.pt. docs/results.md
# ("Choosing the checkpoint on every fifth held-out sample") measures the two rules.
val_stride: 5
val_latent: prior
