# RVF threshold calibration on the validation split (paper, Sec. Finite-Horizon RVF; docs/risk.md).
#   dugmr stage=calibrate run_dir=runs/rvf_dugm
name: calibrate
_target_: dugmr.stages.calibrate.run
rvf: ${run_dir}/rvf.pt          # written by stage=rvf_train
dataset: ${run_dir}/dataset     # written by stage=rvf_collect (its validation split)
min_recall: 0.90                # paper: Recall >= 0.90, at the level below
# Which recall the constraint reads (the paper leaves it open): event = the share of validation collision
# episodes with an alarm inside the H-step window before the collision (a collision warned in time), step =
# the weighted share of positive steps above the threshold. Default event: the paper's operating point
# (recall 90.0 % at FPR 1.14 %) is a warning-level figure; at step level a recall of 0.9 needs most of the
# 4 s window to score high, which an RVF with AUROC ~0.9 reaches only at FPR ~0.25 (docs/risk.md). The FPR
# is the step-level false-alarm rate in both; thresholds.json records both recalls of every candidate.
recall_level: event
max_fpr: 0.25                   # paper: FPR <= 0.25
min_warning_s: 0.5              # paper: mean collision-warning time W >= 0.5 s (definition: docs/risk.md)
return_ratio: 0.5               # paper: eps_return = 0.5 eps_on
missed_events: zero             # W of a collision episode without an alarm in the window: zero (our choice) | exclude
fallback: none                  # no feasible candidate: none (eps_on: null) | closest (still feasible: false)
max_table_rows: 500             # candidate rows in thresholds.json (all of them in thresholds_candidates.csv)
eval_batch: 1024
num_threads: auto             # auto (free CPUs; dugmr/threads.py) or an integer >= 1
