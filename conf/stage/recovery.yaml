# Recovery policy: PPO on recovery decisions with the nominal policy and the RVF frozen
# (paper, Sec. Recovery Policy and Runtime Switching; docs/recovery.md). Resumable: run the same command again.
#   dugmr stage=recovery run_dir=runs/dugm_r        # needs run_dir/{nominal.pt, rvf.pt, thresholds.json}
name: recovery
_target_: dugmr.stages.recovery_ppo.run
nominal: ${run_dir}/nominal.pt        # the frozen nominal policy (stage=nominal)
rvf: ${run_dir}/rvf.pt                # the frozen RVF (stage=rvf_train)
thresholds: ${run_dir}/thresholds.json  # eps_on / eps_return (stage=calibrate)
# env/observation/perception/model of the nominal policy's run: auto = the config.yaml beside nominal.pt
policy_config: auto
# Recovery network initialization (paper: "an independent policy network"; its initialization is not given).
# nominal (our default): a copy of the frozen nominal actor's weights, trained on from there; the copy is its
# own parameters (nothing shared, the nominal actor stays frozen). It starts recovery at the nominal
# behaviour instead of at random actions, which on a CPU budget matters: with scratch, the first updates'
# training CR was 0.38 against 0.20 for the nominal policy alone (docs/recovery.md). scratch: a fresh draw.
init: nominal
seed_offset: 4241                     # the recovery run's seed = seed + this (its env and weight draws differ from nominal's)
max_env_steps_per_batch: 2_000_000  # after this many env steps a batch is used short; none at all is an error (RVF never triggers)
num_envs: 64                          # environments stepped together (all of them, nominal and recovery steps)
frames_per_batch: 2048                # recovery transitions (decisions) per PPO update
total_frames: 400_000                 # recovery transitions in all
num_threads: 2
reward:                               # paper, Eqs. recovery-risk-reward ... recovery-regularization
  alpha: 1.0                          # r_risk = alpha (r_t - r_t+1)
  goal: 8.0                           # final success
  collision: -12.0                    # final collision
  timeout: -4.0                       # final timeout
  handoff: -4.0                       # the nominal continuation after a handoff ends in collision or timeout
  clearance: -0.25                    # -0.25 (max(0, 0.35 - k)/0.35)^2
  clearance_range: 0.35               # m
  forward: -0.20                      # -0.20 v when k < 0.35 m and v > 0
  forward_range: 0.35                 # m
  reg_const: -0.01                    # -0.01 - 0.005 |a|^2 - 0.01 |a - a_prev|^2
  reg_action: -0.005
  reg_change: -0.01
ppo:                                  # as the nominal stage except where noted (our choices; the paper gives none)
  lr: 3.0e-4
  anneal_lr: true
  gamma: 0.99                         # per decision (one recovery transition), see docs/recovery.md
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coef: 0.001
  critic_coef: 0.5
  loss_critic_type: l2
  clip_value: null                    # value clipping (ClipPPOLoss clip_value); null = off
  epochs: 4
  minibatch_size: 256
  max_grad_norm: 0.5
  normalize_advantage: true
  reward_scale: 1.0                   # recovery rewards are already O(1-10)
  adam_eps: 1.0e-5
eval:
  every: 20                           # updates between validations of the switching controller
  episodes: 64                        # the nominal stage's fixed procedural validation tasks
  seed: ${validation_seed}            # the nominal stage's validation set (conf/config.yaml)
  max_steps: ${env.max_steps}
  baseline: true                      # also validate the nominal policy alone once, at the start
  final: true
checkpoint:
  every: 2
log:
  window: 200                         # training episodes in the recent SR/CR/TR
progress: true
