# Parallel multirun on this machine: Hydra's joblib launcher with one process per core.
#   dugmr -m hydra/launcher=local_parallel stage=nominal stage.num_threads=1 observation=ogm,dugm seed=0,1
# (hydra/launcher=joblib works too: this preset only fixes n_jobs.) Give each job stage.num_threads=1 so
# that jobs x threads <= cores.
defaults:
  - joblib

n_jobs: 2
backend: loky
