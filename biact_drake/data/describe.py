"""What a set of episode files holds, checked to be one task recorded one way (what a checkpoint
records of its training data, so that a policy is evaluated on the task and signals it learned)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from biact_drake.core.config import CAMERA_NAMES
from biact_drake.core.errors import UserError
from biact_drake.data.episodes import ATTRIBUTE_DEFAULTS, comparable_attribute, open_episode, plain_attribute


class MixedEpisodesError(UserError, ValueError):
    """The episodes of a training run do not come from one task and one recording set-up."""


# Episode attributes that must agree across a training set (None where an episode lacks one).
UNIFORM_ATTRS = (
    "task",
    "record_rate_hz",
    "force_filter_cutoff_hz",
    "camera_config",
    "station_config",
    "effort_recorded",
)


def describe_episodes(paths: Sequence[str | Path]) -> dict:
    """What a set of episode files holds, checked to be one task recorded one way.

    Returns the task, the sorted objects, each episode's (name, object, seed, the scripted
    operator's grasp opening, the object's colour in the images, the stand's offset, the nudge, the
    demonstrator's touch rate), the image size per
    camera and the common attributes of :data:`UNIFORM_ATTRS`: what a checkpoint records of its
    training data, so that a policy is evaluated on the task, cameras and signals it learned from.
    Raises :class:`MixedEpisodesError` naming the first file that differs (another task, image
    size, camera or station config, record rate or force filter).
    """
    if not paths:
        raise ValueError("no episodes to describe")
    reference, first = None, None
    episodes = []
    for path in paths:
        path = Path(path)
        with open_episode(path) as f:
            attrs = {key: plain_attribute(f.attrs.get(key)) for key in UNIFORM_ATTRS}
            attrs["image_size"] = {name: list(f[f"observations/images/{name}"].shape[1:3]) for name in CAMERA_NAMES}
            optional = {key: plain_attribute(f.attrs.get(key, default)) for key, default in ATTRIBUTE_DEFAULTS.items()}
            episodes.append(
                {
                    "name": path.name,
                    "object": str(f.attrs["object"]),
                    "seed": int(f.attrs["seed"]),
                    "grasp_opening": optional["grasp_opening"],
                    "object_color": optional["object_color"],
                    "stand_offset": optional["stand_offset"],
                    "nudge_mm": optional["nudge_mm"],
                    "touch_rate": optional["touch_rate"],
                }
            )
        if reference is None:
            reference, first = attrs, path.name
            compared = {key: comparable_attribute(key, value) for key, value in attrs.items()}
            continue
        for key, value in attrs.items():
            # Configs as the current code reads them: a field added since takes its default.
            if comparable_attribute(key, value) != compared[key]:
                shown = {
                    k: (str(v)[:60] + "…" if len(str(v)) > 60 else v)
                    for k, v in ((first, reference[key]), (path.name, value))
                }
                raise MixedEpisodesError(
                    f"the episodes mix {key}: {first} has {shown[first]!r}, {path.name} has {shown[path.name]!r}; "
                    "train on episodes of one task recorded one way (one collection per folder)"
                )
    return {
        **reference,
        "objects": sorted({e["object"] for e in episodes}),
        "episodes": episodes,
    }
