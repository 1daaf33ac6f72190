# Metrics as CSV/JSONL in the run directory (metrics.csv, metrics.jsonl); nothing reaches the network.
# Every other logger writes these files too and adds its backend (wandb.yaml, tensorboard.yaml).
name: csv
_target_: dugmr.loggers.CSVLogger
flush_every: 1
