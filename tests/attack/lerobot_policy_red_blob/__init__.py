"""A tiny differentiable, vision-dependent LeRobot policy for the white-box attack's tests (a plugin).

`red_blob` perceives the cube as the redness-weighted centroid of its top-camera image (as
`tests/attack/vision_victim.py`'s `RedBlobVictim`, here in torch), back-projects it onto the table
and plays the scripted expert's plan for that estimate: one chunk per episode (`chunk_size` =
`n_action_steps` = the episode's length), read at step 0 as ACT reads its chunks. The plan is a
simulation, so its gradient is the plan's Jacobian in the estimated cube position, by central
differences at the table's centre. LeRobot loads it like any third-party policy
(`--policy.path=DIR --policy.discover_packages_path=lerobot_policy_red_blob`).
"""

from .configuration_red_blob import RedBlobConfig
from .modeling_red_blob import RedBlobPolicy, save_red_blob

__all__ = ["RedBlobConfig", "RedBlobPolicy", "save_red_blob"]
