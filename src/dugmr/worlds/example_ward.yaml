# A small example world in the dugmr world-file format (docs/worlds.md): an L-shaped ward corridor
# with a nurses' station, a bed parked in the corridor, a waiting corner and three walking routes.
name: example_ward
description: L corridor (2.4 m wide) 14 m x 10 m, furnishings as boxes and circles, 3 pedestrian routes.
segments:                      # [x1, y1, x2, y2], metres; walls have no thickness
  - [0.0, 0.0, 14.0, 0.0]      # south wall of the long corridor
  - [14.0, 0.0, 14.0, 10.0]    # east wall of the north branch
  - [14.0, 10.0, 11.6, 10.0]   # north end
  - [11.6, 10.0, 11.6, 2.4]    # west wall of the north branch
  - [11.6, 2.4, 0.0, 2.4]      # north wall of the long corridor
  - [0.0, 2.4, 0.0, 0.0]       # west end
boxes:                         # center [x, y], size [length, width], yaw (rad)
  - {center: [4.0, 0.35], size: [1.9, 0.7], yaw: 0.0}     # parked bed
  - {center: [13.6, 6.0], size: [0.8, 1.2], yaw: 0.0}     # nurses' desk
circles:                       # [x, y, radius]
  - [8.0, 2.1, 0.2]            # plant
  - [12.0, 8.5, 0.25]          # chair
pedestrians:                   # route: waypoints walked forth and back; group: present only in tasks of that group
  - {route: [[5.5, 1.6], [11.0, 1.6], [12.8, 3.0], [12.8, 9.0]], speed: 0.9, radius: 0.25, wait: 1.0}
  - {route: [[13.0, 9.0], [12.6, 1.2], [2.0, 1.2]], speed: 0.7, radius: 0.22, wait: 2.0, group: busy}
  - {route: [[6.0, 0.4], [6.0, 2.0]], speed: 0.5, radius: 0.25, wait: 3.0, group: busy}
tasks:                         # start [x, y, yaw], goal [x, y]; seed is stored with the task for evaluation
  - {start: [1.0, 1.2, 0.0], goal: [12.8, 9.0], seed: 0, group: quiet}
  - {start: [12.8, 9.0, -1.57], goal: [1.0, 1.2], seed: 1, group: quiet}
  - {start: [1.0, 1.6, 0.0], goal: [12.8, 8.0], seed: 2, group: busy}
  - {start: [12.2, 7.6, -1.57], goal: [2.0, 1.6], seed: 3, group: busy}
