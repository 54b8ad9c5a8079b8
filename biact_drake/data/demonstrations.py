"""A scripted demonstration of a task, recorded as an episode: the task layer's demonstration with
the episode recorder added to its diagram."""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Sequence

from biact_drake.data.config import RecorderConfig
from biact_drake.data.episodes import ATTRIBUTE_DEFAULTS, OWN_COLOR, Episode
from biact_drake.data.recorder import AddEpisodeRecorder
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks.demonstration import Demonstration, run_scripted_demonstration
from biact_drake.tasks.grasping import GraspPlan


@dc.dataclass
class RecordedDemonstration(Demonstration):
    """A :class:`~biact_drake.tasks.demonstration.Demonstration` and, when recorded, its episode."""

    episode: Episode | None = None


def run_demonstration(
    task: str,
    object_name: str | None = None,
    seed: int = 0,
    config: StationConfig | None = None,
    *,
    record: bool = False,
    cameras: CameraConfig | None = None,
    recorder: RecorderConfig | None = None,
    meshcat=None,
    plan: GraspPlan | None = None,
    grasp_opening: str = "fitted",
    object_color: Sequence[float] | None = None,
    stand_offset: Sequence[float] | None = None,
    nudge_mm: float = 0.0,
    touch_rate: float = 0.0,
) -> RecordedDemonstration:
    """One scripted demonstration of ``task``, judged from the simulator's state (see
    :func:`~biact_drake.tasks.demonstration.run_scripted_demonstration` for the arguments).

    With ``record``, the demonstration is also recorded with both cameras (``cameras``, the
    paper's 360×640 by default) and returned as ``.episode``, whose attributes carry the task,
    object, seed, duration, the grasp opening, the object's colour, the stand's offset, the nudge,
    the demonstrator's touch rate and ``success_<stage>`` of each stage.
    """
    config = config or StationConfig()
    if record and cameras is None:
        cameras = CameraConfig()

    def add_recorder(builder, station):
        return AddEpisodeRecorder(builder, station, config, recorder, cameras=cameras)

    demo = run_scripted_demonstration(
        task,
        object_name,
        seed,
        config,
        cameras=cameras if record else None,
        add_systems=add_recorder if record else None,
        meshcat=meshcat,
        plan=plan,
        grasp_opening=grasp_opening,
        object_color=object_color,
        stand_offset=stand_offset,
        nudge_mm=nudge_mm,
        touch_rate=touch_rate,
    )
    episode = None
    if record:
        attrs = {"task": task, "object": demo.object_name, "seed": seed, "duration_s": demo.duration}
        attrs["grasp_opening"] = grasp_opening
        attrs["object_color"] = OWN_COLOR if object_color is None else [float(c) for c in object_color]
        offset = ATTRIBUTE_DEFAULTS["stand_offset"] if stand_offset is None else stand_offset
        attrs["stand_offset"] = [float(v) for v in offset]
        attrs["nudge_mm"] = float(nudge_mm)
        attrs["touch_rate"] = float(touch_rate)
        attrs.update({f"success_{stage}": ok for stage, ok in demo.stages.items()})
        episode = demo.added.episode(attrs)
    return RecordedDemonstration(**{f.name: getattr(demo, f.name) for f in dc.fields(demo)}, episode=episode)
