# Evaluate one controller on a benchmark (docs/benchmark.md):
#   dugmr stage=evaluate controller=<name> benchmark=clinical|procedural
# Writes run_dir/episodes.jsonl (one record per episode) and run_dir/summary.json (SR, CR, TR, mean
# successful speed, per density, and the resolved config). Defaults: controller=stop, benchmark=clinical.
defaults:
  - override /controller@_global_.controller: stop
  - override /benchmark@_global_.benchmark: clinical

name: evaluate
_target_: dugmr.stages.evaluate.run
num_threads: auto             # auto (free CPUs, re-checked between batches; dugmr/threads.py) or an integer >= 1
progress: true                # a line every progress_every steps
progress_every: 200
episodes_file: episodes.jsonl
summary_file: summary.json
near_ped_distance: 0.45     # m: 'near a pedestrian' = a pedestrian surface within this of the robot centre (docs/metrics.md)
save_trajectories: true     # run_dir/trajectories.npz: robot path per step, pedestrians every trajectory_stride steps (report figures)
trajectory_stride: 5
