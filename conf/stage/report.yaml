# Table I from evaluation runs (docs/benchmark.md): dugmr stage=report stage.runs='[runs/evaluate/*]'
# Collects run_dir/summary.json of every directory the globs match and writes a Markdown table with the
# paper's Table I rows beside ours (paper rows: Isaac Sim, 90 episodes; ours: this simulator).
name: report
_target_: dugmr.stages.report.run
runs: ["runs/evaluate/*"]     # globs of run directories (or of summary.json files)
benchmark: clinical           # only summaries of this benchmark; null = all
output: docs/results_table.md
output_tex: docs/results_table.tex   # Table I's layout as LaTeX (booktabs); null = skip
# our method (summary's "method") -> the paper's Table I row it reproduces
paper_rows:
  dwa: DWA
  mppi: Nav2 MPPI
  orca: ORCA
  drl_vo: DRL-VO
  policy (ogm): OGM
  policy (ogm_v2): OGM-V2
  policy (ddgm): DDGM
  policy (ddgm_fi): DDGM+FI
  policy (dugm): DUGM
  policy (lidar_history): LiDAR history
  dugm + recovery: DUGM + recovery
  ogm + recovery: OGM + recovery
  lidar_history + recovery: LiDAR history + recovery
# Figures (null = none): outcome bars per density (outcomes_<benchmark>.png) and, for the tasks below, every
# run's robot path in its own colour with the pedestrians' paths (trajectories_<benchmark>.png; needs the
# runs' trajectories.npz, written by stage=evaluate)
figures: docs/figures
trajectory_tasks: [3, 45, 75]   # clinical: one low (0-29), medium (30-59) and high (60-89) density task
