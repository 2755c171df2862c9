"""Task registry: protocol ``task.type`` → (config dataclass, task class).

A new task (ball, door, planar examples) is a module here with its config and a class
implementing planners.ocp.Task; the transcription and the solvers do not change.
``TASK_CONFIGS`` holds the config classes alone (light: what protocol validation needs);
``TASKS`` adds the task classes, imported (with CasADi) on first use.
"""
from planners.tasks.open_door_config import OpenDoorConfig
from planners.tasks.push_ball_config import PushBallConfig
from planners.tasks.push_block_config import PushBlockConfig

TASK_CONFIGS = {"push_block": PushBlockConfig, "push_ball": PushBallConfig,
                "open_door": OpenDoorConfig}


def __getattr__(name: str):
    if name == "TASKS":
        from planners.tasks.open_door import OpenDoor
        from planners.tasks.push_ball import PushBall
        from planners.tasks.push_block import PushBlock
        return {"push_block": (PushBlockConfig, PushBlock), "push_ball": (PushBallConfig, PushBall),
                "open_door": (OpenDoorConfig, OpenDoor)}
    raise AttributeError(f"module 'planners.tasks' has no attribute {name!r}")
