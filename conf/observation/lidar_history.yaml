# LiDAR history: the 4 most recent scans (oldest to newest) with explicit validity.
defaults:
  - /observation_common/default@_here_
  - _self_

name: lidar_history
