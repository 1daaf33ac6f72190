# Metrics as CSV/JSONL in the run directory. Alternatives arrive with the training stages (wandb offline,
# tensorboard); nothing here reaches the network.
name: csv
