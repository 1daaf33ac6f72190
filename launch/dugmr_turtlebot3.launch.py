"""Launch DUGM-R as the local planner of a TurtleBot3 (ROS 2 Humble or Jazzy; docs/deployment.md).

    ros2 launch launch/dugmr_turtlebot3.launch.py bundle:=$HOME/dugmr/onnx
    ros2 launch launch/dugmr_turtlebot3.launch.py bundle:=$HOME/dugmr/onnx twist_stamped:=true   # Jazzy bringup

Runs ``python -m dugmr.ros.node`` with the Python that has dugmr installed (``python`` argument, default
``python3``): dugmr need not be a colcon package.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.substitutions import LaunchConfiguration


def generate_launch_description() -> LaunchDescription:
    args = {
        "python": "python3",
        "bundle": "none",  # none: torch networks of `run`
        "run": "checkpoints/dugm",
        "rate": "10.0",
        "scan_timeout": "0.3",
        "lookahead": "1.5",
        "twist_stamped": "false",
        "threads": "1",
        "scan_period": "0.2",  # the LDS-01's 5 Hz; 0: the control step (a 10 Hz LiDAR)
    }
    decls = [DeclareLaunchArgument(k, default_value=v) for k, v in args.items()]
    params = []
    for k in args:
        if k != "python":
            params += ["-p", [k, ":=", LaunchConfiguration(k)]]
    node = ExecuteProcess(
        cmd=[LaunchConfiguration("python"), "-m", "dugmr.ros.node", "--ros-args", *params],
        output="screen",
        name="dugmr_local_planner",
    )
    return LaunchDescription([*decls, node])
