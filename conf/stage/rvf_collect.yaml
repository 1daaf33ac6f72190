# RVF dataset: deterministic nominal-policy rollouts without recovery, labelled with the finite-horizon
# collision return (paper, Sec. Finite-Horizon RVF; docs/risk.md). Resumable: run the same command again.
#   dugmr stage=rvf_collect run_dir=runs/rvf_dugm stage.policy=<run>/nominal.pt [stage.episodes=300]
name: rvf_collect
_target_: dugmr.stages.rvf_collect.run
policy: ${run_dir}/nominal.pt   # the frozen nominal policy (nominal stage's nominal.pt or checkpoints/latest.pt)
# env/observation/perception/model of the policy's training run: auto = the config.yaml beside the checkpoint
# (or one level up, for checkpoints/latest.pt); a path; or none = this run's sections. The checkpoint's
# observation type and config hash are checked against the result either way.
policy_config: auto
dataset: ${run_dir}/dataset     # sharded memory-mapped dataset (layout: src/dugmr/risk/dataset.py)
episodes: 50_000                # paper: 50,000 deterministic nominal episodes; stage.episodes=300 for a small run
horizon: 40                     # paper: H = 40 control steps (4 s at 10 Hz)
num_envs: 64                    # environments stepped together (our choice, as the nominal stage)
episodes_per_shard: 256         # our choice: one shard ~ 256 episodes; the unit of atomic writes and resume
# Our choice (the paper does not say how it stores the data): every positive step is kept, a negative with
# this probability; its sampling weight 1 / neg_fraction keeps weighted metrics unbiased.
neg_fraction: 0.1
val_fraction: 0.2               # our choice: share of episodes in the validation split (by episode id)
split_seed: ${seed}             # seeds the episode split and the negative draws (hashes of id and step)
env_seed: 100_000               # shard k resets the env with env_seed + k (apart from training seeds 0.. and validation_seed)
num_threads: 2
progress: true
