"""Side by side: the ball protocols' plans (seeds 0, 1, 4) tracked in pybullet with four sets of
damping gains Kd (the thesis's Gazebo gains are (10, 15, 15, 1, 1)); final error to the target
[mm].

    .venv/bin/python bench/ball_gains.py
"""
import numpy as np
from dataclasses import replace
from lab.protocol import protocol as P
from lab.sim import sim as S
from planners.planning import PlanningProblem
for name in ("ball_30", "ball"):
    proto = P.load(f"protocols/{name}.yaml")
    pb = PlanningProblem(proto.robot, proto.task, proto.solver)
    plans = {s: pb.plan(seed=s) for s in (0, 1, 4)}
    c = proto.controller
    for kd in [(20, 20, 20, 3, 3), (20, 20, 20, 1, 1), (10, 15, 15, 3, 3), (20, 20, 20, 5, 5)]:
        errs = []
        for s, plan in plans.items():
            out = S.simulate(plan, proto.robot, proto.task, replace(c, kd=kd), proto.sim)
            errs.append(round(1e3*np.linalg.norm(out.final_object_pose[:2]-np.array(plan.target)),1))
        print(name, kd, "err_mm seeds 0,1,4:", errs, flush=True)
