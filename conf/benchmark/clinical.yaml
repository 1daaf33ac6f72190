# The held-out clinical-logistics benchmark (docs/benchmark.md): src/dugmr/worlds/clinical.yaml,
# 3 crowd densities x 30 fixed start-goal tasks = 90 episodes. Terminal conditions of the paper's benchmark:
# success within 0.25 m of the goal, collision at robot-centre distance <= 0.19 m, timeout after 200 s.
name: clinical
kind: world_file
world_file: clinical.yaml     # a bare name finds the packaged world (src/dugmr/worlds/)
max_steps: 2000               # 200 s at dt = 0.1 s
goal_tolerance: 0.25          # m
collision_distance: 0.19      # m, robot centre to the nearest surface (0.101 m surface clearance)
densities: [low, medium, high]
tasks: null                   # null = every task of the selected densities; or a list of task ids
tasks_per_density: null       # null = all 30; a small number for smoke runs (the first n of each density)
seeds: [0, 1, 2]              # evaluation seeds: each reruns every task with another noise stream (LiDAR noise and
                              # dropouts; the scripted pedestrians then meet another robot path); tasks stay fixed
batch_size: null              # envs simulated together; null = every selected task in one batch
# The pedestrians' behaviour on this benchmark, merged over env.pedestrians (docs/benchmark.md, "Pedestrian
# condition"): null = the training config's (every pedestrian reactive, as benchmark=clinical_reactive). The
# calibration of docs/calibration.md is not complete; its provisional best point is benchmark=clinical_animated.
pedestrians: null
