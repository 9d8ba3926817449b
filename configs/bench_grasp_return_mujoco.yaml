# Grasp + return alone in MuJoCo with configs/gear_assembly_mujoco.yaml's settings: the short run of
# `taskctl bench motion --backend mujoco`.
base: gear_assembly_mujoco.yaml
task: tasks/grasp_return.yaml
