"""Stage 3: MuJoCo (the scene, open-loop replay, disturbances, closed-loop tracking)."""
