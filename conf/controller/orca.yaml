# controller=orca: ORCA (van den Berg et al. 2011) with RVO2's linear programs; tracked pedestrians as agents,
# unexplained scan points as static discs. Needs an env with tracks (make_env(..., tracks=True)).
# See src/dugmr/control/orca.py and docs/controllers.md.
name: orca
_target_: dugmr.control.orca.ORCAController
time_horizon: 5.0              # s; CrowdNav's ORCA baseline (Chen et al. 2019, crowd_sim/envs/policy/orca.py)
time_horizon_obst: 5.0         # s; CrowdNav's ORCA baseline
neighbor_dist: 10.0            # m; CrowdNav's ORCA baseline
max_neighbors: 10              # CrowdNav's ORCA baseline (also the RVO2 examples)
pedestrian_radius: 0.24        # m; the tracker's circle-fit radius (conf/perception/tracker.yaml fit_radius)
explain_margin: 0.15           # m; scan points this close to a track's disc belong to it (ours)
obstacle_radius: 0.0           # m; static scan points are points (ours)
num_sectors: 36                # nearest static point per 10-degree sector (ours: bounds the LP size)
# footprint_radius: unset = the env's collision_distance (0.19 m, paper)
safety_margin: 0.05            # m added to the robot radius (ours)
heading_gain: 2.0              # 1/s; w = gain * heading error of the holonomic velocity (ours)
slowdown_distance: 0.5         # m; preferred speed ramps to 0 at the final goal (ours)
# dt: unset = the env's control step (0.1 s), RVO2's timeStep
