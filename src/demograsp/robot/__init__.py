"""The robot stage: a simulated Mitsubishi PA10-6C arm with a Barrett BH8-280 hand (MuJoCo).

`arm.py`: the model, forward / inverse kinematics, `reachable()` for the learner's reward;
`execute.py`: `execute(skill, object_pose)` runs a skill and judges the grasp (SPEC §8).
Import the function as `from demograsp.robot.execute import execute` (the package does not
re-export it, so `demograsp.robot.execute` stays the module).
"""

from demograsp.robot.arm import Arm, IKResult, load_model, reachable

__all__ = ["Arm", "IKResult", "load_model", "reachable"]
