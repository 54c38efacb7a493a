"""Stage 3: MuJoCo (the scene, open-loop replay, disturbances, closed-loop tracking)."""

from mascot_mj.media.glbackend import import_mujoco

# Before any module here imports mujoco: a MUJOCO_GL that mujoco refuses must not stop physics.
import_mujoco()
