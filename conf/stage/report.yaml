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
