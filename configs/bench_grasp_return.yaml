# Grasp + return alone with make run's settings: the short run of `taskctl bench motion`.
base: gear_assembly.yaml
task: tasks/grasp_return.yaml
