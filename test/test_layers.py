"""The core never needs ROS: every module outside codesign_ros/nodes/ imports without rclpy or
any ROS message package (the nodes, and the CLI's `replay`, are the ROS layer)."""
import subprocess
import sys
from pathlib import Path

import codesign_ros

CORE = sorted(p.stem for p in Path(codesign_ros.__file__).parent.glob("*.py")
              if p.stem not in ("__init__", "__main__"))
ROS = ("rclpy", "rosidl_runtime_py", "std_msgs", "std_srvs", "geometry_msgs",
       "visualization_msgs", "builtin_interfaces", "rcl_interfaces", "ament_index_python")


def test_the_core_imports_without_ros():
    assert {"evolution", "ppo", "policies", "viz", "inheritance"} <= set(CORE)
    code = "\n".join(
        ["import sys", f"sys.modules.update(dict.fromkeys({ROS!r}))"]  # importing them fails
        + [f"import codesign_ros.{m}" for m in CORE]
        + ["print('ok')"])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
