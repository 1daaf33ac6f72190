# CSV/JSONL plus TensorBoard event files in <run_dir>/tensorboard (pip install 'dugmr[tensorboard]').
name: tensorboard
_target_: dugmr.loggers.TensorboardLogger
subdir: tensorboard
flush_every: 1
