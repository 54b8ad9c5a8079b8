"""The Bi-ACT paper's tasks: scenes, scripted operators and stage judges."""

from __future__ import annotations

from biact_drake.station import SceneHook

TASKS = ("pick_place", "drawer")


def scene_for(task: str, object_name: str | None = None) -> SceneHook | None:
    """The scene hook a recorded episode of ``task`` (with ``object_name``) was made in."""
    if task == "pick_place":
        from biact_drake.tasks.pick_place import pick_place_scene

        if object_name is None:
            raise ValueError("the pick_place task needs an object name")
        return pick_place_scene(object_name)
    if task == "drawer":
        from biact_drake.tasks.drawer import DEFAULT_OBJECT, drawer_scene

        return drawer_scene(object_name or DEFAULT_OBJECT)
    if task.startswith("teleop_"):  # recordings of the teleoperation scenarios
        from biact_drake.config import StationConfig
        from biact_drake.teleop import make_scenario

        return make_scenario(task.removeprefix("teleop_"), StationConfig()).scene
    raise ValueError(f"unknown task {task!r}; the tasks are {', '.join(TASKS)}")
