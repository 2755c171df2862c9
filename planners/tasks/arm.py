"""What every task of the arm (block, ball, door) sets up the same way from its robot model:
the weight check of (5.14), the start configuration, the tool's radius, the other links'
clearance capsules (planners.clearance), and the robot coordinates' count and names."""
from __future__ import annotations

import numpy as np

from planners.clearance import Clearance
from planners.tasks import arm_cost


class ArmTask:
    def __init__(self, robot, config, q_start, tool_radius: float):
        arm_cost.check_weights(config, robot)
        self.robot, self.config = robot, config
        self.q_start = np.asarray(q_start, float)
        self.tool_radius = float(tool_radius)
        self.clearance = Clearance(robot)       # the other links' capsules, kept off the object
        self.nr = robot.nq
        self.joint_names = tuple(robot.joint_names)
