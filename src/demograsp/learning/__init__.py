"""Skill learning (paper §IV-C): 3D grid SOM -> state quality -> Q-learning -> grasp skill.

`learn_trajectory(demos)` is the whole learner (see `trajectory.py`); `GraspSkill` and
`SkillLibrary` (skill.py) store its results with the object.
"""

from demograsp.learning.gridworld import GridWorld, GridWorldEnv, state_quality
from demograsp.learning.qlearning import greedy_path, q_iteration, q_learning
from demograsp.learning.skill import GraspSkill, SkillLibrary, learn_skill
from demograsp.learning.som import GridSOM3D
from demograsp.learning.trajectory import LearningResult, learn_trajectory

__all__ = ["GridSOM3D", "GridWorld", "GridWorldEnv", "GraspSkill", "LearningResult",
           "SkillLibrary", "greedy_path", "learn_skill", "learn_trajectory", "q_iteration",
           "q_learning", "state_quality"]
