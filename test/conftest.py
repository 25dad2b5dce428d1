import os

# DDS discovery stays on this machine, on a domain of the test run's own (ARCHITECTURE.md).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

PAPER_TASKS = ("Pusher-v1", "Thrower-v0", "Carrier-v1", "Catcher-v0")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
