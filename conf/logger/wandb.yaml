# CSV/JSONL plus Weights & Biases. Offline by default: runs sync later with `wandb sync <run_dir>/wandb/...`.
# Online only when asked: logger=wandb logger.mode=online (WANDB_MODE in the environment wins over both).
name: wandb
_target_: dugmr.loggers.WandbLogger
project: dugmr
entity: null
mode: offline
run_name: null     # wandb run name; default: the run directory name
group: null
tags: []
flush_every: 1
