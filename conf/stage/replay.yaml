# A controller on a recorded ROS 2 bag (docs/deployment.md):
#   dugmr stage=replay stage.bag=<bag dir>                                  # DUGM-R of stage.run, torch
#   dugmr stage=replay stage.bag=<bag dir> stage.backend=onnx stage.bundle=<onnx dir>
#   dugmr stage=replay stage.bag=<bag dir> controller=dwa                   # any controller
name: replay
_target_: dugmr.stages.replay.run
bag: null               # the input bag directory (sqlite3 or mcap)
run: checkpoints/dugm   # DUGM-R artifacts (backend=torch)
backend: torch          # torch | onnx
bundle: null            # the ONNX bundle (backend=onnx)
scan_topic: /scan
odom_topic: /odom
goal_topic: null        # null: /local_goal if the bag has it, else /goal_pose
goal: null              # [x, y] in the odometry frame: a fixed goal instead of a topic
reference_topic: /cmd_vel   # the bag's own commands, compared with the replay's
scan_rate: auto         # auto: one step per scan, refused unless the scan period is the control step; hold
scan_timeout: 0.3       # s: a scan older than this at a step -> stop; a longer gap restarts the tracker
odom_timeout: 0.2       # s: no odometry this recent -> stop
odom_jump: 0.5          # m: a jump of the odometry between two messages is a reset
nan_beams: stop         # stop | invalid: what a NaN beam means (REP 117: erroneous)
out_bag: replay_bag
storage: sqlite3
figure: replay.png
