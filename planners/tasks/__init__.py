"""Task registry: protocol ``task.type`` → (config dataclass, task class).

A new task (ball, door, planar examples) is a module here with its config and a class
implementing planners.ocp.Task; the transcription and the solvers do not change.
"""
from planners.tasks.push_block import PushBlock, PushBlockConfig

TASKS = {"push_block": (PushBlockConfig, PushBlock)}
