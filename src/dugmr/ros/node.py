"""``dugmr_local_planner``: DUGM-R on a TurtleBot3 (ROS 2 Humble or Jazzy; docs/deployment.md).

Subscribes ``/scan`` (sensor_msgs/LaserScan, sensor-data QoS), ``/odom`` (nav_msgs/Odometry), ``/goal_pose``
(geometry_msgs/PoseStamped, odometry frame) and ``/plan`` (nav_msgs/Path from Nav2: the local goal is 1.5 m
along it); publishes ``/cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``twist_stamped:=true`` as
Jazzy's TurtleBot3 bringup expects) at ``rate`` Hz (10), ``/dugmr/risk`` (std_msgs/Float32) and
``/dugmr/mode`` (std_msgs/String). Every decision is :class:`dugmr.deploy.loop.ControlLoop`'s; this module
only converts messages. Run it with ``ros2 launch launch/dugmr_turtlebot3.launch.py`` or
``python -m dugmr.ros.node --ros-args -p bundle:=<onnx dir>``.

Parameters: ``run`` (a DUGM-R run directory, torch networks), ``bundle`` (an ONNX bundle; preferred on the
robot), ``rate`` (Hz), ``scan_timeout`` (s), ``lookahead`` (m), ``twist_stamped`` (bool), ``threads`` (torch),
``scan_period`` (s per LiDAR scan, the tracker's Kalman step: 0.2 for the 5 Hz LDS-01; 0: the control step).
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float32, String

from dugmr.deploy.bag import LidarGeometry, yaw_of
from dugmr.deploy.loop import ControlLoop
from dugmr.deploy.planner import Command, LocalPlanner


def _stamp(msg: Any) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class LocalPlannerNode(Node):
    def __init__(self) -> None:
        super().__init__("dugmr_local_planner")
        p = {
            "run": "checkpoints/dugm",
            "bundle": "none",
            "rate": 10.0,
            "scan_timeout": 0.3,
            "lookahead": 1.5,
            "twist_stamped": False,
            "threads": 1,
            "nan_beams": "stop",
            "scan_period": 0.2,
        }
        for k, v in p.items():
            self.declare_parameter(k, v)
        get = lambda k: self.get_parameter(k).value  # noqa: E731
        import torch

        torch.set_num_threads(int(get("threads")))
        kw: dict[str, Any] = {"scan_timeout": float(get("scan_timeout")), "nan_beams": str(get("nan_beams"))}
        bundle = str(get("bundle"))
        bundle = "" if bundle in ("", "none") else bundle
        planner = LocalPlanner.from_bundle(bundle, **kw) if bundle else LocalPlanner.from_run(get("run"), **kw)
        planner.set_scan_period(float(get("scan_period")) or None)  # 0: the control step
        self.loop = ControlLoop(planner, lookahead=float(get("lookahead")))
        self.stamped = bool(get("twist_stamped"))
        self.cmd_pub = self.create_publisher(TwistStamped if self.stamped else Twist, "cmd_vel", 10)
        self.risk_pub = self.create_publisher(Float32, "dugmr/risk", 10)
        self.mode_pub = self.create_publisher(String, "dugmr/mode", 10)
        self.create_subscription(LaserScan, "scan", self.on_scan, qos_profile_sensor_data)
        self.create_subscription(Odometry, "odom", self.on_odom, 10)
        self.create_subscription(PoseStamped, "goal_pose", self.on_goal, 10)
        self.create_subscription(Path, "plan", self.on_path, 10)
        self.create_timer(1.0 / float(get("rate")), self.on_timer)
        self._last_mode = ""
        self.get_logger().info(f"dugmr: {'ONNX bundle ' + bundle if bundle else 'torch ' + str(get('run'))}")

    def on_scan(self, msg: LaserScan) -> None:
        try:
            self.loop.on_scan(msg.ranges, _stamp(msg), LidarGeometry.of_msg(msg))
        except Exception as exc:  # noqa: BLE001  an impossible scan layout: keep stopping, say why
            self.get_logger().error(f"scan refused: {exc}", throttle_duration_sec=5.0)

    def on_odom(self, msg: Odometry) -> None:
        p, t = msg.pose.pose, msg.twist.twist
        self.loop.on_odom(p.position.x, p.position.y, yaw_of(p.orientation), t.linear.x, t.angular.z)

    def on_goal(self, msg: PoseStamped) -> None:
        frame = "base" if msg.header.frame_id.startswith("base") else "odom"
        self.loop.on_goal(msg.pose.position.x, msg.pose.position.y, frame)

    def on_path(self, msg: Path) -> None:
        self.loop.on_path(np.array([(ps.pose.position.x, ps.pose.position.y) for ps in msg.poses]))

    def on_timer(self) -> None:
        try:
            cmd = self.loop.tick(self.get_clock().now().nanoseconds * 1e-9)
        except Exception as exc:  # noqa: BLE001  the last line of defence: never keep moving on an error
            cmd = self.loop.planner.stop(f"node error: {exc}")
        self.publish(cmd)

    def publish(self, cmd: Command) -> None:
        tw = Twist()
        tw.linear.x, tw.angular.z = float(cmd.v), float(cmd.w)
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = "base_footprint"
            msg.twist = tw
            self.cmd_pub.publish(msg)
        else:
            self.cmd_pub.publish(tw)
        self.risk_pub.publish(Float32(data=float(cmd.risk) if math.isfinite(cmd.risk) else float("nan")))
        self.mode_pub.publish(String(data=cmd.label))
        if cmd.label != self._last_mode:
            self.get_logger().info(f"mode: {cmd.label}")
            self._last_mode = cmd.label


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=argv if argv is not None else sys.argv)
    node = LocalPlannerNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.publish(node.loop.planner.stop("shutdown"))  # leave the robot standing
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
