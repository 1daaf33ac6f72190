# Simulator episodes of a controller as ROS 2 bags (docs/deployment.md):
#   dugmr stage=record                      # DUGM-R of checkpoints/dugm, one episode
#   dugmr stage=record stage.storage=mcap stage.episodes=3
defaults:
  - override /controller@_global_.controller: dugm_r

name: record
_target_: dugmr.stages.record.run
episodes: 1             # one bag per episode: run_dir/bag_<i>; episode i uses env seed = seed + i
max_steps: 600          # control steps per episode at most (60 s)
storage: sqlite3        # sqlite3 (Humble's default) or mcap (Jazzy's default)
distro: humble          # message definitions written into the bag: humble or jazzy
