"""The graph launcher: starts every node as its own process, prefixes their output, stops them all
on SIGINT / SIGTERM, and reports a node that dies by name with a non-zero exit code."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
import rclpy.context
import yaml
from rclpy.node import Node
from rclpy.qos import QoSProfile

from clseg_msgs.msg import TaskEvent
from clseg_nodes.runtime.node import _half_built_node
from clseg_tools.launcher import GraphError, load_graph
from ros_helpers import ROOT, SpinningNode, launched, pid_alive, wait_for

TRANSPORT_GRAPH = ROOT / "params" / "transport_graph.yaml"


def write_graph(tmp_path, nodes, name="g"):
    path = tmp_path / f"{name}_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": name, "nodes": nodes}}))
    return path


def relay(name, src, dst, message_type="clseg_msgs/msg/TaskEvent"):
    return {"name": name, "executable": "relay", "parameters": {"message_type": message_type},
            "remappings": {"input": src, "output": dst}}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_two_node_graph_passes_messages_and_stops_cleanly(tmp_path, sig):
    graph = write_graph(tmp_path, [relay("relay_a", "/l/in", "/l/mid"), relay("relay_b", "/l/mid", "/l/out")])
    test = SpinningNode("launcher_test")
    got = []
    done = threading.Event()
    try:
        with launched(graph) as g:
            g.wait_for_line("[relay_a] ", 60)
            g.wait_for_line("[relay_b] ", 60)
            names = lambda: set(test.node.get_node_names())  # noqa: E731
            wait_for(lambda: {"relay_a", "relay_b"} <= names(), 30, "both nodes in the ROS graph")
            sub = test.node.create_subscription(TaskEvent, "/l/out", lambda m: (got.append(m), done.set()),
                                                QoSProfile(depth=10))
            pub = test.node.create_publisher(TaskEvent, "/l/in", QoSProfile(depth=10))
            wait_for(lambda: pub.get_subscription_count() and sub.get_publisher_count(), 30, "discovery")
            # relay_a -> relay_b may still be matching: publish until one message made it through
            for _ in range(40):
                pub.publish(TaskEvent(task_id=7, task_name="kitchen", event=TaskEvent.EVENT_START))
                if done.wait(0.5):
                    break
            assert done.is_set(), "no message passed through both relays within 20 s"
            pids = g.pids()
            assert len(pids) == 2
            code = g.stop(sig)
        assert code == 0, g.output
        assert got[0].task_id == 7 and got[0].task_name == "kitchen"
        assert "graph 'g' stopped" in g.output
        assert not [p for p in pids if pid_alive(p)], "node processes survived the launcher"
    finally:
        test.close()


def test_node_that_fails_at_start_is_named(tmp_path):
    graph = write_graph(tmp_path, [relay("good", "/c/in", "/c/out"),
                                   relay("broken", "/c/in", "/c/out2", message_type="no_such_pkg/msg/Nope")])
    with launched(graph) as g:
        code = g.wait(60)
    assert code == 1, g.output
    assert "node /broken died with exit code 1" in g.output
    assert "unknown message type 'no_such_pkg/msg/Nope'" in g.output  # the node's own reason, prefixed
    assert "[broken" in g.output
    assert not [p for p in g.pids() if pid_alive(p)]


def test_a_node_whose_constructor_raised_is_found_for_destruction():
    """runtime.node.run destroys a half-built node itself instead of leaving its DDS entities to the
    interpreter's exit (where the launcher test above once waited over 60 s for the process to end)."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    try:
        class Broken(Node):
            def __init__(self) -> None:
                super().__init__("broken_constructor", context=context)
                self.pub = self.create_publisher(TaskEvent, "/broken/out", QoSProfile(depth=1))
                raise ValueError("no such thing")

        with pytest.raises(ValueError) as raised:
            Broken()
        half_built = _half_built_node(raised.value)
        assert isinstance(half_built, Broken)
        assert half_built.pub in list(half_built.publishers)
        Node.destroy_node(half_built)
        assert list(half_built.publishers) == []
    finally:
        rclpy.shutdown(context=context)
    assert _half_built_node(ValueError("raised outside any node")) is None


# A node whose stop signal lands while rclpy's C++ code is calling back into Python: pybind11 turns the
# KeyboardInterrupt raised there into a RuntimeError (the replay graph's pseudo-label node, Ctrl-C'd, logged
# it as FATAL and exited 1). Emulated: the timer callback is interrupted and raises what pybind11 raises.
STOPPED_INSIDE_CPP = """
import os, signal, sys, time
from rclpy.node import Node
from clseg_nodes.runtime.node import run

class Stopped(Node):
    def __init__(self):
        super().__init__("stopped_inside_cpp")
        self.create_timer(0.2, self.tick)

    def tick(self):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5.0)
        except KeyboardInterrupt:
            raise RuntimeError("Unable to convert call argument '0' to Python object")

sys.exit(run(Stopped, []))
"""


def test_a_stop_signal_that_lands_in_rclpy_cpp_code_is_a_stop_not_a_failure():
    r = subprocess.run([sys.executable, "-c", STOPPED_INSIDE_CPP], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "stopping on a signal; it interrupted: RuntimeError: Unable to convert" in r.stderr, r.stderr
    assert "FATAL" not in r.stderr, r.stderr


def test_node_killed_while_running_is_named_and_the_rest_stopped(tmp_path):
    graph = write_graph(tmp_path, [relay("victim", "/k/in", "/k/out"), relay("bystander", "/k/in", "/k/o2")])
    with launched(graph) as g:
        g.wait_for_line("[victim", 60)
        g.wait_for_line("[bystander", 60)
        victim_pid, bystander_pid = g.pids()
        os.kill(victim_pid, signal.SIGKILL)
        code = g.wait(60)
    assert code == 1, g.output
    assert "node /victim died with exit code -9 (killed by SIGKILL)" in g.output
    assert not pid_alive(bystander_pid)


def own_shm_segments(pid: int) -> set[Path]:
    """The Fast DDS shared-memory segments of process `pid`: those whose lock file (`<segment>_el`) it
    holds, found through /proc/locks ("N: FLOCK ADVISORY WRITE <pid> <maj>:<min>:<inode> ...")."""
    inodes = set()
    for line in Path("/proc/locks").read_text().splitlines():
        f = line.split()
        if len(f) > 5 and f[1] == "FLOCK" and f[4] == str(pid):
            inodes.add(int(f[5].split(":")[2]))
    return {Path(str(p)[:-3]) for p in Path("/dev/shm").glob("fastrtps_*_el")
            if re.fullmatch(r"fastrtps_[0-9a-f]{16}_el", p.name) and p.stat().st_ino in inodes}  # not the ports


def test_a_killed_nodes_shared_memory_is_freed(tmp_path):
    graph = write_graph(tmp_path, [{**relay("victim", "/s/in", "/s/out"), "respawn": True, "respawn_delay": 0.2}])
    with launched(graph) as g:
        g.wait_for_line("[victim", 60)
        pid = g.pids()[0]
        wait_for(lambda: own_shm_segments(pid), 30, "the node's Fast DDS shared-memory segment")
        segments = own_shm_segments(pid)
        os.kill(pid, signal.SIGKILL)
        g.wait_for_line("respawn 1)", 60)   # "started /victim (..., pid N, respawn 1)": cleaned before
        left = [s for s in segments if s.exists() or Path(f"{s}_el").exists()]
    assert not left, f"segments of the killed node still in /dev/shm: {left}\n{g.output}"
    assert "zombie segments cleaned" in g.output, g.output


def test_invalid_graph_file_is_refused_before_anything_starts(tmp_path):
    bad = tmp_path / "bad_graph.yaml"
    bad.write_text("/**:\n  ros__parameters: {a: 1}\n")
    with launched(bad) as g:
        code = g.wait(30)
    assert code == 2
    assert "needs a top-level 'graph:' mapping" in g.output
    assert "started" not in g.output


@pytest.mark.parametrize("nodes, message", [
    ([], "non-empty list"),
    ([{"name": "a"}], "'executable' is required"),
    ([{"name": "a", "executable": "relay", "remap": {}}], "unknown keys ['remap']"),
    ([{"name": "a", "executable": "relay"}, {"name": "a", "executable": "relay"}], "repeated: ['/a']"),
    ([{"name": "a", "executable": "relay", "params": ["missing.yaml"]}], "missing.yaml does not exist"),
    ([{"name": "a", "executable": "relay", "netns": "clseg-no-such-ns"}], "network namespace 'clseg-no-such-ns' does not exist"),
])
def test_graph_validation(tmp_path, nodes, message):
    with pytest.raises(GraphError, match=None) as err:
        load_graph(write_graph(tmp_path, nodes))
    assert message in str(err.value)


def test_a_graph_made_from_another_leaves_out_adds_and_replaces_nodes(tmp_path):
    base = write_graph(tmp_path, [relay("a", "/x", "/y"), relay("b", "/y", "/z"), relay("c", "/z", "/w")], "base")
    derived = tmp_path / "derived_graph.yaml"
    derived.write_text(yaml.safe_dump({"graph": {"name": "derived", "from": base.name, "without": ["a"],
                                                 "nodes": [relay("b", "/y", "/q"), relay("d", "/q", "/r")]}}))
    g = load_graph(derived)
    assert g.name == "derived" and [n.name for n in g.nodes] == ["c", "b", "d"]
    assert g.nodes[1].remappings["output"] == "/q"   # b replaced, not repeated

    def refused(graph: dict, message: str) -> None:
        derived.write_text(yaml.safe_dump({"graph": graph}))
        with pytest.raises(GraphError) as err:
            load_graph(derived)
        assert message in str(err.value)

    refused({"from": base.name, "without": ["e"]}, "graph.without: no node ['e']")
    refused({"from": "nowhere.yaml"}, "nowhere.yaml does not exist")
    refused({"without": ["a"], "nodes": [relay("a", "/x", "/y")]}, "'graph.without' needs 'graph.from'")
    refused({"from": base.name, "without": ["a", "b", "c"]}, "all of base_graph.yaml's are 'without'")
    refused({"from": derived.name}, "graph files include each other")


def test_the_robot_graph_is_the_replay_graph_without_the_trainer():
    robot, replay = load_graph(ROOT / "params" / "robot_graph.yaml"), load_graph(ROOT / "params" / "replay_graph.yaml")
    assert robot.nodes == [n for n in replay.nodes if n.name != "trainer"]
    assert robot.use_sim_time == replay.use_sim_time


def test_node_env_reaches_the_node(tmp_path):
    node = relay("relay_env", "/e/in", "/e/out")
    node["env"] = {"RCUTILS_CONSOLE_OUTPUT_FORMAT": "ENVTEST {message}"}
    with launched(write_graph(tmp_path, [node])) as g:
        g.wait_for_line("ENVTEST relaying", 60)  # the node's logger used the format from its env


def test_shipped_graph_files_are_valid():
    graphs = sorted((ROOT / "params").glob("*_graph.yaml"))
    assert graphs, "params/ should hold at least one graph file"
    for path in graphs:
        g = load_graph(path)
        assert g.nodes


_SWALLOWING_NODE = """
import sys, time
from rclpy.node import Node
from clseg_nodes.runtime.node import run

class Swallowing(Node):
    # A callback that catches everything, as third-party code in a callback or a __del__ can: the
    # KeyboardInterrupt that SIGINT raises inside it never reaches the spin loop.
    def __init__(self):
        super().__init__("swallowing")
        self.create_timer(0.01, self.tick)
        print("spinning", flush=True)

    def tick(self):
        try:
            time.sleep(0.5)
        except BaseException:
            pass

sys.exit(run(Swallowing))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_whose_exception_a_callback_swallowed_still_stops_the_node(sig):
    """runtime.node.run remembers the signal and leaves the spin loop at the next spin, so a
    KeyboardInterrupt lost inside a callback (or a __del__) cannot leave a node running until SIGKILL."""
    proc = subprocess.Popen([sys.executable, "-c", _SWALLOWING_NODE], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "spinning", proc.stdout.read()
        time.sleep(0.3)                    # inside tick's sleep most of the time
        proc.send_signal(sig)
        code = proc.wait(timeout=10)
        assert code == 0, proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sigusr1_prints_the_nodes_stacks_and_leaves_it_running():
    """What the launcher sends a node that ignored SIGINT for its shutdown timeout, before SIGTERM: the
    stacks of all its threads (faulthandler, from C), so that a hang outside Python says where it is."""
    proc = subprocess.Popen([sys.executable, "-c", _SWALLOWING_NODE], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "spinning", proc.stdout.read()
        proc.send_signal(signal.SIGUSR1)
        lines = [proc.stdout.readline() for _ in range(3)]
        assert any("thread 0x" in line.lower() for line in lines), lines
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


SIGTERM_CHILD = """
import signal, sys, time
from clseg_tools.launcher import sigterm_as_interrupt
try:
    with sigterm_as_interrupt():
        print("ready", flush=True)
        time.sleep(30)
except KeyboardInterrupt as exc:
    print(f"interrupted by {exc}", flush=True)
finally:
    print("nodes stopped", flush=True)   # where ./clseg eval and the graph benchmarks stop their graph
print("handler restored" if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL else "handler left set", flush=True)
"""


def test_sigterm_stops_a_graph_running_in_a_thread_like_ctrl_c():
    """`./clseg eval` and the whole-graph benchmarks run the graph in a thread; with Python's default
    SIGTERM the process ended at once and left the nodes (in sessions of their own) running."""
    proc = subprocess.Popen([sys.executable, "-c", SIGTERM_CHILD], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    assert out.split("\n")[:3] == ["interrupted by SIGTERM", "nodes stopped", "handler restored"], out
