# PPO-Lagrangian (the paper's OGM--Lagrangian row): the nominal stage's env, reward, networks and PPO recipe
# plus a safety cost, a cost critic and a learned Lagrange multiplier (stages/ppo_lagrangian.py).
#   dugmr stage=ppo_lagrangian observation=ogm     # the paper's row is on OGM: name it (the default observation is dugm)
# Algorithm: Ray, Achiam, Amodei (2019) "Benchmarking Safe Exploration in Deep RL", objective-penalised
# PPO-Lagrangian as in their safety-starter-agents code ("Ray et al." below). docs/training.md
# ("OGM-Lagrangian") gives each value's reason and the departures.
name: ppo_lagrangian
_target_: dugmr.stages.ppo_lagrangian.run
# --- as conf/stage/nominal.yaml (the nominal OGM row's recipe, so the two rows differ only by the constraint)
num_envs: 64
frames_per_batch: 4096
total_frames: 2_000_000
num_threads: auto
collector:
  kind: single
  workers: 2
  exclude_keys: [scan, tracks, truth, final_goal]   # must keep collision and clearance: the cost reads them
ppo:
  lr: 5.0e-4
  anneal_lr: true
  gamma: 0.99
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coef: 0.0005
  critic_coef: 0.5
  loss_critic_type: l2          # also the cost critic's
  clip_value: null
  epochs: 3
  minibatch_size: 512
  max_grad_norm: 0.5            # per network: actor, critic, cost critic
  normalize_advantage: true     # the reward advantage (per minibatch); the cost advantage is only centred
  reward_scale: 0.1             # the reward only; the cost is not scaled
  adam_eps: 1.0e-5
# --- the constraint
lagrangian:
  cost:                         # c_t per step (dugmr/safety_cost.py): from the step's collision flag and clearance
    collision: 1.0              # Safety Gym's indicator cost (Ray et al.): 1 for the colliding step
    near_miss: 1.0              # and 1 for a step that ends nearer than near_miss_clearance (no collision)
    near_miss_clearance: 0.25   # m (robot surface to nearest surface; contact at 0.101): ours, about one 0.1 s step of the fastest closing speed from contact
  cost_limit: 14.0              # d, mean undiscounted episode cost: ours, half the 27.9 the committed DUGM nominal policy incurs on 256 training tasks (docs/training.md)
  cost_gamma: 0.99              # cost GAE discount: Ray et al.'s default cost_gamma
  cost_lmbda: 0.95              # cost GAE lambda: Ray et al.'s default cost_lam
  cost_critic_coef: 0.5         # cost critic loss weight: as ppo.critic_coef (Ray et al. sum the two value losses with equal weight)
  multiplier:
    init: 1.0                   # lambda_0: Ray et al.'s penalty_init
    lr: 0.05                    # Ray et al.'s penalty_lr
    optimizer: adam             # Ray et al.'s (Adam, eps 1e-8); sgd: lambda <- max(0, lambda + lr (J_C - d))
eval:
  every: 20
  episodes: 64
  seed: ${validation_seed}
  max_steps: ${env.max_steps}
  final: true
checkpoint:
  every: 5
log:
  window: 200                   # training episodes in the recent SR/CR/TR, return and episode cost
  curve_every: 10
progress: true
init_from: null              # fine-tuning start (conf/stage/nominal.yaml)
