# The procedural validation set of the nominal stage (stage.eval there): the first episode of each of
# 64 environments of the training generator after seeding with validation_seed (conf/config.yaml). Not
# held out from the training distribution (only from its seeds): compare it with the nominal stage's eval/*.
name: procedural
kind: procedural
world_file: null
max_steps: ${env.max_steps}   # the nominal stage's eval.max_steps
goal_tolerance: ${env.goal_tolerance}
collision_distance: ${env.collision_distance}
densities: [procedural]
tasks: null                   # must stay null: choose fewer episodes with `episodes` (a smaller batch)
tasks_per_density: null
episodes: 64                  # = the nominal stage's eval.episodes
world_seed: ${validation_seed}  # which worlds: the env's seed before the reset that draws them (the validation set)
seeds: [0, 1, 2]              # evaluation seeds: the noise stream after that reset (the worlds stay fixed)
batch_size: null              # must stay null (one batch of `episodes` envs) to reproduce the nominal eval set
