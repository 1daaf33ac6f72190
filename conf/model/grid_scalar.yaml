# The grid-scalar template (paper, network-structure figure): dugmr.models.config.GridScalarConfig.
# Each network (actor, critic, RVF) is its own instance of these blocks; nothing is shared.
# Sizes chosen for the 2-core throughput floor (docs/training.md): ~123k parameters per network for grids.
name: grid_scalar
grid:                    # block 1, 2-D CNN over [C, 64, 64]: 64 -> 16 -> 8 -> 4 cells
  channels: [16, 32, 32]
  kernels: [4, 3, 3]     # 4x4/4 patches first: half the multiply-adds of 8x8/4 (docs/training.md, bench_train)
  strides: [4, 2, 2]
  out: 128
history:                 # block 1 for lidar_history, 1-D CNN over [8, 360] (circular): 360 -> 120 -> 60 -> 30
  channels: [16, 32, 32]
  kernels: [7, 5, 3]
  strides: [3, 2, 2]
  out: 128
scalar: [32]             # block 2, MLP on q_t [4]
fusion: 128              # block 3, linear on [grid features, scalar features]
trunk: [128]             # block 4, MLP
activation: relu
init_log_std: -0.5       # actor: initial state-independent log std (pre-tanh)
head_init_scale: 0.01    # output layers start near zero
