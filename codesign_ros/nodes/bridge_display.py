"""What users see of the simulator bridge: one environment's state on ROS topics.

Every shown step goes out on NS/markers (the scene voxel by voxel), NS/points, NS/node_features,
NS/edges, NS/actions and NS/step (``NS`` = /codesign/sim/<bridge_name>), each message
serialised once, so a recording can take the very bytes the subscribers got.
"""
from __future__ import annotations

import numpy as np
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32MultiArray, String
from visualization_msgs.msg import MarkerArray

from ..envs import EDGE_SCALE
from ..simulation import LocalEnvs
from ..wire import encode_json
from .common import sim_topic
from .views import SceneMarkers, matrix

SHOWN_TYPES = {"markers": MarkerArray, "points": Float32MultiArray,
               "node_features": Float32MultiArray, "edges": Float32MultiArray,
               "actions": Float32MultiArray, "step": String}


class LiveDisplay:
    """Publishers of the shown state, on ``node``, under bridge ``name``'s namespace."""

    def __init__(self, node, name: str):
        self.name = name
        # resolved (namespace included), as recordings name them
        self.topics = {leaf: node.resolve_topic_name(sim_topic(name, leaf)) for leaf in SHOWN_TYPES}
        self.pubs = {leaf: node.create_publisher(cls, self.topics[leaf], 10)
                     for leaf, cls in SHOWN_TYPES.items()}
        self.markers = SceneMarkers()

    def show(self, sid: str, robot_id, envs: LocalEnvs, actions: np.ndarray, reward: float,
             terminated: bool, truncated: bool, ret: float, stamp_s: float) -> dict:
        """Publish the first env's state; return {leaf: (type, CDR bytes)} it published."""
        env = envs.envs[0]
        feats = env.graph_obs(envs.flats[0])
        src, dst = env.graph.edge_index
        d = env.graph.edge_features(feats[:, :2]) * EDGE_SCALE
        edges = np.stack([src, dst, d[:, 0], d[:, 1]], axis=1)
        shown = {
            "markers": self.markers(env.scene(), stamp_s),
            "points": matrix(env.point_positions(), ("node", "xy")),
            "node_features": matrix(feats, ("node", "feature")),
            "edges": matrix(edges, ("edge", "src_dst_dx_dy")),
            "actions": matrix(actions, ("actuator",)),
            "step": String(data=encode_json("sim_step", {
                "schema": "codesign_ros/sim_step/1", "bridge": self.name, "session": sid,
                "robot_id": robot_id, "t": env._t, "reward": reward, "terminated": terminated,
                "truncated": truncated, "episode_return": ret})),
        }
        # serialized once: the same bytes go to the subscribers and into a recording
        shown = {leaf: (type(msg), serialize_message(msg)) for leaf, msg in shown.items()}
        for leaf, (_, data) in shown.items():
            self.pubs[leaf].publish(data)
        return shown
