# RVF training: class-weighted BCE on the rvf_collect dataset, early stopping on validation AUPRC
# (paper, Sec. Finite-Horizon RVF; docs/risk.md). Resumable: run the same command again.
#   dugmr stage=rvf_train run_dir=runs/rvf_dugm
name: rvf_train
_target_: dugmr.stages.rvf_train.run
dataset: ${run_dir}/dataset     # written by stage=rvf_collect
out: rvf.pt                     # best epoch, relative to run_dir
model_from_policy: true         # the policy's grid-scalar template (paper: same structure, independent weights)
# Class weight of the positives: auto = (weighted negatives) / (weighted positives) of the training split, with
# the sampling weights inside (paper: class-weighted BCE, formula not given; our choice), or a number.
pos_weight: auto
init_seed_offset: 7919          # the RVF's initial weights use seed + this (never the nominal actor's draw)
batch_size: 256                 # our choice
lr: 3.0e-4                      # our choice (Adam)
weight_decay: 0.0
max_grad_norm: 1.0
max_epochs: 30
steps_per_epoch: null           # null = one pass over the training split per epoch
patience: 4                     # epochs without a validation AUPRC gain of more than min_delta before stopping
min_delta: 1.0e-4
thresholds: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.634, 0.7, 0.8, 0.9]   # recall/FPR logged at these (0.634: the paper's)
eval_batch: 1024
in_memory_gb: 4.0               # the training split is loaded into RAM when smaller than this
num_threads: auto             # auto (free CPUs; dugmr/threads.py) or an integer >= 1
progress: true
