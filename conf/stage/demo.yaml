# The main job until the learning stages land: one episode of the default world rendered to a GIF
# (driven by a goal-seeking scripted controller), then the env speed table.
name: demo
_target_: dugmr.stages.demo.run
num_envs: 1
max_steps: 400
gif: episode.gif
gif_every: 2          # keep every n-th frame
bench_batches: [1, 16, 64, 256]
bench_steps: 200
