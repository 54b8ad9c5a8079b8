"""The Bi-ACT policy: ACT (Zhao et al. 2023) with force in and out.

    config.py         PolicyConfig, load_policy_config ("paper", "cpu", or a YAML file)
    backbone.py       the ResNet-18-style image backbone
    act.py            the network (ACT) and its loss
    normalization.py  NormStats: per-dimension mean/std, stored in checkpoints
    dataset.py        EpisodeDataset: samples from episode files
    train.py          train(): episode files -> last.pt, best.pt, loss.png
    checkpoint.py     save_checkpoint, load_checkpoint
    inference.py      ActPolicy (load + predict)
    ensembler.py      TemporalEnsembler (ACT's temporal ensembling, torch-free)
    bench.py cli.py   `biact-drake bench policy`, `biact-drake train`

The names below import lazily, so ``import biact_drake.policy`` does not load torch.
"""

import importlib

_EXPORTS = {
    "PolicyConfig": "config",
    "PolicyConfigError": "config",
    "load_policy_config": "config",
    "ACT": "act",
    "NormStats": "normalization",
    "EpisodeDataset": "dataset",
    "TrainResult": "train",
    "load_checkpoint": "checkpoint",
    "CheckpointError": "checkpoint",
    "ActPolicy": "inference",
    "TemporalEnsembler": "ensembler",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
