"""`./clseg topic|node|param|service` (ros2cli's verbs over rclpy) against real nodes over DDS: a launched
mapper and relay, and this test's own 10 Hz and latched publishers. Each command runs as its own
process, as a user would run it."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image

from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import MapBlockUpdate, RGBDFrame, TaskEvent
from clseg_msgs.srv import SaveMap
from clseg_nodes.qos import LATCHED, pipeline
from clseg_tools.ros_cli.convert import DEFAULT_TRUNCATE, InterfaceError, fill, interface_class, to_csv, to_yaml
from ros_helpers import ROOT, SpinningNode, launched, rgbd_frame_msg, wait_for

RATE_HZ = 10.0


def clseg(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clseg_tools.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def ok(*args: str, timeout: float = 60) -> str:
    r = clseg(*args, timeout=timeout)
    assert r.returncode == 0, f"clseg {' '.join(args)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def run_parallel(*commands: tuple[str, ...], timeout: float = 60) -> list[subprocess.CompletedProcess]:
    """Several independent commands at once (each mostly waits for discovery): the module stays short."""
    procs = [subprocess.Popen([sys.executable, "-m", "clseg_tools.cli", *c], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT) for c in commands]
    done = []
    for c, p in zip(commands, procs):
        out, err = p.communicate(timeout=timeout)
        done.append(subprocess.CompletedProcess(list(c), p.returncode, out, err))
    return done


def stdout_of(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 0, f"clseg {' '.join(r.args)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def stderr_of_failure(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 1, f"clseg {' '.join(r.args)} exited {r.returncode}, not 1:\n{r.stdout}\n{r.stderr}"
    return r.stderr


class Graph:
    def __init__(self, test: SpinningNode, launched_graph, tmp: Path) -> None:
        self.test, self.launched, self.tmp = test, launched_graph, tmp


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """mapper (ground-truth labels) + relay /cli/in -> /cli/out; this process publishes TaskEvents on
    /cli/in at 10 Hz, the same on /cli/pipeline with the pipeline topics' QoS (reliable, transient local,
    a history of 30) and one latched TaskEvent on /cli/latched."""
    tmp = tmp_path_factory.mktemp("ros_cli")
    nodes = [
        {"name": "mapper", "executable": "mapper", "params": [str(ROOT / "params" / "mapper.yaml")],
         "parameters": {"use_ground_truth": True, "save_dir": str(tmp / "maps")}},
        {"name": "cli_relay", "executable": "relay", "parameters": {"message_type": "clseg_msgs/msg/TaskEvent"},
         "remappings": {"input": "/cli/in", "output": "/cli/out"}},
    ]
    path = tmp / "cli_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "ros_cli", "nodes": nodes}}))
    test = SpinningNode("ros_cli_test")
    n = test.node
    pub = n.create_publisher(TaskEvent, "/cli/in", QoSProfile(depth=10))
    piped = n.create_publisher(TaskEvent, "/cli/pipeline", pipeline(30))
    count = [0]

    def tick() -> None:
        count[0] += 1
        pub.publish(TaskEvent(task_id=42, task_name=f"room_{count[0]}", event=TaskEvent.EVENT_END))
        piped.publish(TaskEvent(task_id=43, task_name=f"room_{count[0]}", event=TaskEvent.EVENT_END))

    n.create_timer(1.0 / RATE_HZ, tick)
    latched = n.create_publisher(TaskEvent, "/cli/latched", LATCHED)
    latched.publish(TaskEvent(task_id=7, task_name="kept for late joiners", event=TaskEvent.EVENT_START))
    try:
        with launched(path) as g:
            wait_for(lambda: {"mapper", "cli_relay"} <= set(n.get_node_names()), 60, lambda: f"both nodes:\n{g.output}")
            wait_for(lambda: pub.get_subscription_count() > 0, 30, "the relay's subscription")
            yield Graph(test, g, tmp)
    finally:
        test.close()


LISTINGS = {"topics": ("topic", "list", "-t"), "info": ("topic", "info", "/cli/in", "-v"), "nodes": ("node", "list"),
            "services": ("service", "list", "-t"), "params": ("param", "list", "/mapper")}


@pytest.fixture(scope="module")
def listings(graph):
    """The commands that wait the whole spin time, run together once."""
    return {key: stdout_of(r) for key, r in zip(LISTINGS, run_parallel(*LISTINGS.values()))}


def test_topic_list_shows_the_topics_with_types(listings):
    lines = listings["topics"].splitlines()
    assert "/cli/out [clseg_msgs/msg/TaskEvent]" in lines, lines
    assert "/map_updates [clseg_msgs/msg/MapBlockUpdate]" in lines, lines


def test_service_list_and_param_list(listings):
    assert "/mapper/save_map [clseg_msgs/srv/SaveMap]" in listings["services"].splitlines(), listings["services"]
    assert "  viz_period" in listings["params"].splitlines(), listings["params"]


def test_topic_echo_once_prints_the_message_as_yaml(graph):
    out = ok("topic", "echo", "/cli/out", "--once")
    assert out.rstrip().endswith("---"), out
    msg = yaml.safe_load(out.rstrip()[: -len("---")])
    assert msg["task_id"] == 42 and msg["event"] == TaskEvent.EVENT_END
    assert msg["task_name"].startswith("room_") and list(msg["header"]) == ["stamp", "frame_id"]
    assert ok("topic", "echo", "/cli/out", "--once", "--field", "task_id").strip() == "42\n---"


def test_topic_echo_gets_a_latched_message(graph):
    """Transient local because the publisher is: the message published before the echo started arrives."""
    out = ok("topic", "echo", "/cli/latched", "--once", "--timeout", "20")
    assert "task_name: kept for late joiners" in out, out


def test_topic_hz_of_a_10_hz_publisher(graph):
    out = ok("topic", "hz", "/cli/out", "--window", "20", "--duration", "2.5")
    rates = [float(m) for m in re.findall(r"^average rate: ([0-9.]+)$", out, re.M)]
    assert rates, out
    assert 7.0 <= rates[-1] <= 13.0, out
    assert re.search(r"^\tmin: [0-9.]+s max: [0-9.]+s std dev: [0-9.]+s window: \d+$", out, re.M), out


def test_topic_hz_of_a_transient_local_topic_counts_new_messages_not_its_history(graph):
    """A pipeline topic's writer keeps 30 messages for late joiners; hz must not take them, handed over at
    once, for a rate (ros2cli's hz subscribes volatile)."""
    wait_for(lambda: graph.test.node.count_publishers("/cli/pipeline") > 0, 10, "the pipeline publisher")
    time.sleep(3.5)                                           # the writer's history is full
    out = ok("topic", "hz", "/cli/pipeline", "--window", "100", "--duration", "2.5")
    rates = [float(m) for m in re.findall(r"^average rate: ([0-9.]+)$", out, re.M)]
    assert rates, out
    assert 7.0 <= max(rates) <= 13.0, out


def test_topic_info_counts_publishers_and_subscribers(listings):
    out = listings["info"]
    assert "Type: clseg_msgs/msg/TaskEvent" in out and "Publisher count: 1" in out and "Subscription count: 1" in out, out
    publisher, subscriber = out.split("Subscription count: 1")
    assert "Node name: ros_cli_test" in publisher and "Endpoint type: PUBLISHER" in publisher, out
    assert "Node name: cli_relay" in subscriber and "Endpoint type: SUBSCRIPTION" in subscriber, out
    assert "Reliability: RELIABLE" in out, out


def test_topic_pub_reaches_a_latched_subscriber(graph):
    """The default QoS (reliable, transient local) matches a transient-local reader, as clseg's are."""
    got: list[TaskEvent] = []
    graph.test.node.create_subscription(TaskEvent, "/cli/from_cli", got.append, LATCHED)
    out = ok("topic", "pub", "/cli/from_cli", "clseg_msgs/msg/TaskEvent", "{task_id: 5, task_name: from the cli}",
             "--once")
    assert "publishing #1: clseg_msgs.msg.TaskEvent(" in out, out
    wait_for(lambda: got, 10, "the published message")
    assert got[0].task_id == 5 and got[0].task_name == "from the cli"


def test_ctrl_c_ends_echo_with_exit_code_0(graph):
    proc = subprocess.Popen([sys.executable, "-m", "clseg_tools.cli", "topic", "echo", "/cli/out"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:  # the first message
            if line.startswith("---"):
                break
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "Traceback" not in err, err


def test_messages_to_yaml_and_back_like_ros2():
    """In process, no DDS: ros2 topic echo's shortening of arrays and strings, and the request's fields
    from YAML with the conversions and refusals of `service call`."""
    img = Image(height=2, width=200, encoding="mono8", data=bytes(range(200)) * 2)
    text = to_yaml(img)
    plain = yaml.safe_load(text)
    assert list(plain) == ["header", "height", "width", "encoding", "is_bigendian", "step", "data"]
    assert len(plain["data"]) == DEFAULT_TRUNCATE + 1 and plain["data"][-1] == "..." and plain["data"][:3] == [0, 1, 2]
    assert len(yaml.safe_load(to_yaml(img, truncate=None))["data"]) == 400
    assert yaml.safe_load(to_yaml(img, no_arr=True))["data"] == "<sequence type: uint8, length: 400>"
    assert yaml.safe_load(to_yaml(CameraInfo(), no_arr=True))["k"] == "<array type: double[9]>"
    assert to_csv(TaskEvent(task_id=3, task_name="a")) == "0,0,,3,a,0"
    info = fill(CameraInfo(), {"width": 640, "k": [1, 0, 0, 0, 1, 0, 0, 0, 1], "header": {"frame_id": 5}})
    assert info.width == 640 and info.k[4] == 1.0 and info.header.frame_id == "5"
    for values, message in [({"width": -1}, "outside [0, 4294967295]"), ({"k": [1.0]}, "holds exactly 9 values"),
                            ({"height": 1.5}, "is an integer (uint32)"), ({"header": 3}, "needs a mapping"),
                            ({"roi": {"nope": 1}}, "'nope' is not a field of sensor_msgs/msg/CameraInfo.roi")]:
        with pytest.raises(InterfaceError, match=re.escape(message)):
            fill(CameraInfo(), values)
    assert interface_class("clseg_msgs/SaveMap", "srv") is SaveMap


def test_node_list_and_info(listings):
    assert {"/mapper", "/cli_relay"} <= set(listings["nodes"].splitlines())
    info = ok("node", "info", "/mapper")
    assert "    /map_updates: clseg_msgs/msg/MapBlockUpdate" in info, info
    assert "    /mapper/save_map: clseg_msgs/srv/SaveMap" in info, info


def test_param_get_set_and_refusals(graph):
    assert ok("param", "get", "/mapper", "viz_period").strip() == "Double value is: 2.0"
    assert ok("param", "set", "/mapper", "viz_period", "3").strip() == "Set parameter successful"  # int -> double
    got, out_of_range, read_only = run_parallel(("param", "get", "mapper", "viz_period", "--hide-type"),
                                                ("param", "set", "/mapper", "viz_period", "0.01"),  # (0.1, 3600)
                                                ("param", "set", "/mapper", "voxel_size", "0.1"))
    assert stdout_of(got).strip() == "3.0"
    err = stderr_of_failure(out_of_range)
    assert "Setting parameter failed" in err and "out of range" in err, err
    assert "read-only" in stderr_of_failure(read_only)
    assert ok("param", "get", "/mapper", "viz_period", "--hide-type").strip() == "3.0"  # the refusals changed nothing


def test_saving_a_map_without_a_surface_writes_the_map_and_says_there_is_no_mesh(graph):
    target = graph.tmp / "empty_map"
    r = clseg("service", "call", "/mapper/save_map", "clseg_msgs/srv/SaveMap", f"{{path: {target}}}")
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}\nthe graph:\n{graph.launched.output}"
    assert "success=True" in r.stdout and "no mesh: the map has no surface to mesh yet" in r.stdout, r.stdout
    assert target.with_suffix(".npz").is_file() and not target.with_suffix(".ply").exists()


def test_service_call_saves_the_map(graph):
    # A few frames first, so that the map has a surface to mesh.
    n = graph.test.node
    updates: list[MapBlockUpdate] = []
    n.create_subscription(MapBlockUpdate, "/map_updates", updates.append, pipeline(20))
    frames = n.create_publisher(RGBDFrame, "/frames", pipeline(5))
    wait_for(lambda: frames.get_subscription_count() > 0, 30, "the mapper's frame subscription")
    for i, f in enumerate(generate_scene("source_a", 4, 3, 80, 60)):
        frames.publish(rgbd_frame_msg(f, i))
    wait_for(lambda: sum(not u.is_snapshot for u in updates) == 3, 30, "three frames in the map")
    target = graph.tmp / "saved_map"
    r = clseg("service", "call", "/mapper/save_map", "clseg_msgs/srv/SaveMap", f"{{path: {target}}}")
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}\nthe graph:\n{graph.launched.output}"
    out = r.stdout
    assert f"requester: making request: clseg_msgs.srv.SaveMap_Request(path='{target}')" in out, out
    assert "response:\nclseg_msgs.srv.SaveMap_Response(success=True" in out, out
    assert target.with_suffix(".npz").is_file() and target.with_suffix(".ply").is_file()


def test_errors_name_the_problem(graph):
    results = run_parallel(
        ("topic", "echo", "/no/such/topic", "--once", "--spin-time", "1"),
        ("topic", "echo", "/cli/out", "clseg_msgs/msg/NoSuchType", "--once"),
        ("service", "call", "/mapper/save_map", "clseg_msgs/srv/SaveMap", "{pth: /tmp/x}"),
        ("service", "call", "/mapper/save_map", "clseg_msgs/srv/SaveMap", "{path: [}"),
        ("service", "call", "/mapper/no_such_service", "clseg_msgs/srv/SaveMap", "--timeout", "1"),
        ("param", "get", "/no_such_node", "x", "--spin-time", "1"))
    expected = ["no publishers on /no/such/topic; topics:",
                "unknown msg type 'clseg_msgs/msg/NoSuchType'",
                "'pth' is not a field of clseg_msgs/srv/SaveMap request (its fields: path)",
                "not valid YAML",
                "timed out after 1 s waiting for the service /mapper/no_such_service",
                "node /no_such_node not found after 1 s"]
    for r, text in zip(results, expected):
        err = stderr_of_failure(r)
        assert text in err, f"clseg {' '.join(r.args)}: {err}"


# A verb whose DDS teardown never returns, holding the GIL (ctypes.PyDLL keeps it), as Fast DDS 2.14's
# participant teardown did once in a suite run (see CliNode.close): the process must still end.
HUNG_TEARDOWN = """
import ctypes, sys
from clseg_tools.ros_cli.session import CliError, CliNode, run_verb

def verb(args):
    with CliNode(0.1) as cli:
        cli.node.destroy_node = lambda: ctypes.PyDLL(None).sleep(600)
        if args == "fail":
            raise CliError("the verb failed")
        print("the verb's output")
    return 0

sys.exit(run_verb(verb, sys.argv[1]))
"""


@pytest.mark.parametrize("outcome", ["fail", "succeed"])
def test_a_hung_dds_teardown_ends_the_process(outcome):
    # A process ended in its teardown leaves its Fast DDS shared-memory port behind, and the next
    # participant to try that port prints "open_and_lock_file failed" on stdout (seen once in a suite
    # run: the "fail" case's port, then this "succeed" case's stdout). Clear dead ports first, as the
    # launcher does before every graph.
    from clseg_tools.launcher import clean_dead_shared_memory
    clean_dead_shared_memory(lambda line: None)
    r = subprocess.run([sys.executable, "-c", HUNG_TEARDOWN, outcome], capture_output=True, text=True, cwd=ROOT,
                       timeout=60, env={**os.environ, "CLSEG_TEARDOWN_TIMEOUT_S": "2"})
    assert r.returncode == 1, f"exit {r.returncode}\n{r.stdout}\n{r.stderr}"
    assert "Timeout (0:00:02)!" in r.stderr, r.stderr
    if outcome == "fail":    # the error line comes out before the teardown
        assert r.stderr.index("error: the verb failed") < r.stderr.index("Timeout"), r.stderr
    else:
        assert r.stdout == "the verb's output\n", r.stdout
