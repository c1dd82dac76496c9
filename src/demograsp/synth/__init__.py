"""The demonstration studio: a MuJoCo scene of a person grasping objects across a table, seen by
the robot's stereo head, rendered into recordings with exact ground truth (issue 2).

Modules: textures (procedural wood and printed labels), meshes (textured object meshes), hand
(articulated hand and grasp postures), world (MJCF, cameras), body (posing the demonstrator),
motion (minimum-jerk reaches and the timeline), audio (speech track), studio
(`render_recording`), objects_views (`write_object_views`), sheet (contact sheets).
"""

import os

# headless rendering with the machine's Mesa EGL unless the caller chose a backend; must be
# set before mujoco is first imported
os.environ.setdefault("MUJOCO_GL", "egl")
