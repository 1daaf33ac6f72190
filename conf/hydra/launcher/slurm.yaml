# Slurm through Hydra's submitit launcher (pip install 'dugmr[slurm]'): one job per sweep point.
#   dugmr -m hydra/launcher=slurm stage=nominal experiment=paper_cpu \
#         observation=ogm,ogm_v2,ddgm,ddgm_fi,dugm,lidar_history seed=0,1,2 hydra.launcher.partition=<name>
# Each job trains on CPU cores (the simulator and the small networks need no GPU); a job that hits its
# time limit is requeued by submitit and continues with: dugmr stage=nominal resume=<its run_dir>.
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 4
tasks_per_node: 1
nodes: 1
mem_gb: 16
gpus_per_node: 0
partition: null
account: null
qos: null
array_parallelism: 64
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
