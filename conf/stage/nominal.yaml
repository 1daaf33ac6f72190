# Nominal policy: PPO (TorchRL: Collector, GAE, ClipPPOLoss) on the simulator's nominal reward.
# Networks: conf/model/; reward constants: conf/env/corridor.yaml (reward.*). docs/training.md explains each.
name: nominal
_target_: dugmr.stages.nominal_ppo.run
num_envs: 64                  # environments stepped together in one batched env
frames_per_batch: 4096        # env-steps per update: num_envs x 64 steps
total_frames: 2_000_000       # default budget; experiment=quick / paper_cpu change it
num_threads: auto             # torch/numba threads: auto (free CPUs: affinity, cgroup quota, load; dugmr/threads.py) or an integer >= 1
collector:
  kind: single                # single: Collector over the batched env; multi_sync: MultiSyncCollector
  workers: 2                  # multi_sync only: processes, each with num_envs / workers environments
  exclude_keys: [scan, tracks, truth, final_goal]   # not needed for learning: not copied into batches
ppo:
  lr: 5.0e-4
  anneal_lr: true             # linear decay to 0 over total_frames
  gamma: 0.99
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coef: 0.0005
  critic_coef: 0.5
  loss_critic_type: l2
  clip_value: null            # value clipping (ClipPPOLoss clip_value); null = off
  epochs: 3                   # 3 not 4: the update is most of the 2-core budget (docs/training.md)
  minibatch_size: 512         # 8 minibatches x 3 epochs = 24 Adam steps per update
  max_grad_norm: 0.5           # per network (actor and critic clipped separately)
  normalize_advantage: true
  reward_scale: 0.1           # the learner sees reward x scale (terminal terms are +60/-100); logs are raw
  adam_eps: 1.0e-5
eval:
  every: 20                   # updates between validation runs (also once at the end)
  episodes: 64                # fixed procedural validation tasks, one per environment
  seed: ${validation_seed}    # the validation set (conf/config.yaml; disjoint from training seeds by convention)
  max_steps: ${env.max_steps}
  final: true                 # also validate after the last update
checkpoint:
  every: 5                    # updates between atomic checkpoints (run_dir/checkpoints/latest.pt)
log:
  window: 200                 # training episodes in the recent SR/CR/TR and return
  curve_every: 10             # updates between learning-curve redraws (curve.png)
progress: true                # terminal progress bar
# Fine-tuning: a policy checkpoint (nominal.pt or a run's checkpoints/latest.pt, same observation and model)
# whose actor and critic start a fresh run, e.g. init_from=checkpoints/dugm/nominal.pt; null = random init.
init_from: null
