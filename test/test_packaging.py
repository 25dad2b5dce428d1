"""The repository builds as a ROS 2 ament_python package, laid out where `ros2 run` looks."""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.fail("colcon is part of the project's environment (requirements.txt)")
    ws = tmp_path_factory.mktemp("ws")
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    for rel in tracked:
        dst = ws / "src" / "codesign_ros" / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, dst)
    env = dict(os.environ, AMENT_PREFIX_PATH=str(Path(sys.prefix)))
    proc = subprocess.run([str(colcon), "build"], cwd=ws, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws / "install" / "codesign_ros"


def test_colcon_installs_the_ament_index_marker_and_share_files(install):
    share = install / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "codesign_ros").is_file()
    assert (share / "codesign_ros" / "package.xml").is_file()
    for name in ("paper.yaml", "quick.yaml", "smoke.yaml"):
        assert (share / "codesign_ros" / "config" / name).is_file()
    assert (share / "codesign_ros" / "msg_schemas" / "generation_report.schema.json").is_file()
    assert (share / "codesign_ros" / "launch" / "codesign.launch.py").is_file()
    # the nodes' Fast DDS profile (UDP only) travels with the package
    site = next((install / "lib").glob("python3.*/site-packages"))
    assert (site / "codesign_ros" / "data" / "fastdds_udp.xml").is_file()


def test_the_installed_executable_runs(install):
    exe = install / "lib" / "codesign_ros" / "codesign"
    assert os.access(exe, os.X_OK)
    site = next((install / "lib").glob("python3.*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    # as `ros2 run codesign_ros codesign` would start it: the script itself, by its shebang
    proc = subprocess.run([str(exe), "run", "--help"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "--method" in proc.stdout


def test_the_installed_nodes_start(install, tmp_path):
    lib = install / "lib" / "codesign_ros"
    for exe in ("evolution_manager", "trainer_worker", "simulator_bridge"):
        assert os.access(lib / exe, os.X_OK), exe
    site = next((install / "lib").glob("python3.*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)  # the installed node finds its own profile
    log = tmp_path / "bridge.log"
    proc = subprocess.Popen([str(lib / "simulator_bridge")], env=env, cwd=tmp_path,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 60
        while "simulator bridge bridge ready" not in log.read_text():
            assert time.time() < deadline and proc.poll() is None, log.read_text()
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in log.read_text()
