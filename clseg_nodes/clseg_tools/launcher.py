"""Graph launcher: `./clseg launch params/<graph>.yaml` (ros2 launch is not on PyPI).

A graph file is plain YAML, simple enough to turn into a ROS 2 launch file later:

    graph:
      name: transport                 # for the logs
      use_sim_time: false             # passed to every node as the use_sim_time parameter
      nodes:
        - name: relay_a               # node name (required, unique)
          package: clseg_nodes        # default clseg_nodes
          executable: relay           # console entry point of the package (required)
          namespace: ""               # optional
          params: [relay.yaml]        # parameter files, relative to the graph file
          parameters: {depth: 5}      # inline parameters, applied after the files
          remappings: {input: /a, output: /b}
          required: true              # when it exits the whole graph stops (default true)
          respawn: false              # when it exits (crash, kill -9), start it again (default false)
          respawn_delay: 1.0          # seconds before it is started again
          env: {ROS_DOMAIN_ID: "7"}   # extra environment of the node's process
          netns: ""                   # run it in this Linux network namespace (`ip netns exec`; root):
                                      # how the two-host test puts the trainer on a second "machine"

A graph can be another graph with changes, so that a node is written down once:

    graph:
      name: robot
      from: replay_graph.yaml         # that graph's nodes and use_sim_time (relative to this file)
      without: [trainer]              # ... less these nodes (each must be in it)
      nodes: []                       # ... plus these; one with the name of a node there replaces it

Every node runs as its own process in its own session (Ctrl-C reaches only the launcher, which
forwards SIGINT so that each node shuts down cleanly), with every output line prefixed by the node
name. When a node exits on its own, the others are stopped; the launcher exits 0 if that node
exited 0 and non-zero, naming the node, if it failed. A node with `respawn` is started again
instead (as ros2 launch's respawn), with a line that names it, its exit code and the signal that
killed it; the nodes' own persisted state (trainer output_dir, mapper autosave) is what it resumes from.

A node that dies without destroying its DDS participant (kill -9, a crash) leaves its Fast DDS
shared-memory segment behind in /dev/shm, in RAM until reboot (64 MB each with params/fastdds.xml;
3.4 GB after a day of test runs here). The launcher runs eProsima's `fastdds shm clean` (shipped with
the ROS wheels; it removes the segments and ports whose lock no live process holds) when it starts and
whenever a node was killed by a signal.
"""
from __future__ import annotations

import os
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Protocol, cast

import yaml

INSTALL_LIB = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[2])) / "ros2_ws" / "install" / "lib"


class GraphError(ValueError):
    """The graph file is invalid; the message names the file and the problem."""


@dataclass
class NodeSpec:
    name: str
    executable: str
    package: str = "clseg_nodes"
    namespace: str = ""
    params: list[Path] = field(default_factory=list)
    parameters: dict[str, Any] = field(default_factory=dict)
    remappings: dict[str, str] = field(default_factory=dict)
    required: bool = True
    respawn: bool = False
    respawn_delay: float = 1.0
    env: dict[str, str] = field(default_factory=dict)
    netns: str = ""

    @property
    def fqn(self) -> str:
        ns = self.namespace.strip("/")
        return f"/{ns}/{self.name}" if ns else f"/{self.name}"


@dataclass
class Graph:
    name: str
    use_sim_time: bool
    nodes: list[NodeSpec]


NODE_KEYS = {"name", "executable", "package", "namespace", "params", "parameters", "remappings", "required",
             "respawn", "respawn_delay", "env", "netns"}


# Parameters every ROS node has (rclpy declares them itself).
ROS_BUILTIN_PARAMETERS = {"use_sim_time", "start_type_description_service"}


def _check_parameters(spec: NodeSpec, where: str) -> None:
    """A graph's inline parameters of a clseg node must be in its table, with allowed values: ROS
    ignores an override of a parameter nobody declares, so a typo would pass unnoticed."""
    from clseg_nodes.params import NODES, table
    if spec.package != "clseg_nodes" or spec.executable not in NODES:
        return
    try:   # unknown names, values out of range or not among the choices
        table(spec.executable).resolve({k: v for k, v in spec.parameters.items() if k not in ROS_BUILTIN_PARAMETERS})
    except ValueError as exc:
        raise GraphError(f"{where} ({spec.name}): {exc} (docs/nodes/{spec.executable}.md)") from exc


def load_graph(path: Path, _including: tuple[Path, ...] = ()) -> Graph:
    """Parse and validate a graph file (and the graph it is made `from`, if any)."""
    path = path.resolve()
    if path in _including:
        raise GraphError(f"{path}: graph files include each other: "
                         + " -> ".join(str(p) for p in (*_including, path)))
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise GraphError(f"{path}: cannot read graph file ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise GraphError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("graph"), dict):
        raise GraphError(f"{path}: a graph file needs a top-level 'graph:' mapping "
                         "(per-node parameter files, '/**: ros__parameters:', are given under 'params')")
    g = doc["graph"]
    base: Graph | None = None
    if "from" in g:
        if not isinstance(g["from"], str) or not g["from"]:
            raise GraphError(f"{path}: 'graph.from' must name a graph file")
        base_path = path.parent / g["from"]
        if not base_path.is_file():
            raise GraphError(f"{path}: graph.from: {base_path} does not exist")
        base = load_graph(base_path, (*_including, path))
    without = g.get("without") or []
    if without and base is None:
        raise GraphError(f"{path}: 'graph.without' needs 'graph.from' (the graph to leave nodes out of)")
    if not isinstance(without, list) or not all(isinstance(n, str) for n in without):
        raise GraphError(f"{path}: 'graph.without' must be a list of node names")
    kept = [] if base is None else [n for n in base.nodes if n.name not in without]
    missing = sorted(set(without) - {n.name for n in (base.nodes if base else [])})
    if missing:
        raise GraphError(f"{path}: graph.without: no node {missing} in {g['from']}")
    raw_nodes = g.get("nodes", [] if base is not None else None)
    if not isinstance(raw_nodes, list) or not (raw_nodes or kept):
        raise GraphError(f"{path}: 'graph.nodes' must be a non-empty list"
                         + (f" (or 'graph.from' leaves none: all of {g['from']}'s are 'without')" if base else ""))
    nodes: list[NodeSpec] = []
    for i, raw in enumerate(raw_nodes):
        where = f"{path}: graph.nodes[{i}]"
        if not isinstance(raw, dict):
            raise GraphError(f"{where} must be a mapping")
        unknown = set(raw) - NODE_KEYS
        if unknown:
            raise GraphError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(NODE_KEYS)}")
        for key in ("name", "executable"):
            if not isinstance(raw.get(key), str) or not raw[key]:
                raise GraphError(f"{where}: '{key}' is required")
        params = raw.get("params", [])
        params = [params] if isinstance(params, str) else params
        files = [(path.parent / p).resolve() for p in params]
        for f in files:
            if not f.is_file():
                raise GraphError(f"{where} ({raw['name']}): parameter file {f} does not exist")
        spec = NodeSpec(name=raw["name"], executable=raw["executable"],
                        package=raw.get("package", "clseg_nodes"), namespace=raw.get("namespace", ""),
                        params=files, parameters=dict(raw.get("parameters") or {}),
                        remappings={str(k): str(v) for k, v in (raw.get("remappings") or {}).items()},
                        required=bool(raw.get("required", True)), respawn=bool(raw.get("respawn", False)),
                        respawn_delay=float(raw.get("respawn_delay", 1.0)),
                        env={str(k): str(v) for k, v in (raw.get("env") or {}).items()},
                        netns=str(raw.get("netns") or ""))
        _check_parameters(spec, where)
        if spec.netns and not Path("/run/netns", spec.netns).exists():
            raise GraphError(f"{where} ({spec.name}): network namespace '{spec.netns}' does not exist "
                             f"(make it with `ip netns add {spec.netns}`)")
        nodes.append(spec)
    replaced = {n.fqn for n in nodes}
    nodes = [n for n in kept if n.fqn not in replaced] + nodes
    names = [n.fqn for n in nodes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise GraphError(f"{path}: node names must be unique, repeated: {dupes}")
    sim_time_default = base.use_sim_time if base is not None else False
    return Graph(name=str(g.get("name", path.stem)), use_sim_time=bool(g.get("use_sim_time", sim_time_default)),
                 nodes=nodes)


def node_command(spec: NodeSpec, use_sim_time: bool, scratch: Path) -> list[str]:
    """The command line that starts one node, as `ros2 run` with --ros-args would."""
    exe = INSTALL_LIB / spec.package / spec.executable
    if not exe.is_file():
        raise GraphError(f"node '{spec.name}': executable {spec.package}/{spec.executable} not found "
                         f"({exe}); is it listed in the package's entry points?")
    cmd = ["ip", "netns", "exec", spec.netns] if spec.netns else []  # execs the node: same pid, same signals
    cmd += [sys.executable, str(exe), "--ros-args", "-r", f"__node:={spec.name}"]
    if spec.namespace:
        cmd += ["-r", f"__ns:=/{spec.namespace.strip('/')}"]
    for f in spec.params:
        cmd += ["--params-file", str(f)]
    inline = {"use_sim_time": use_sim_time, **spec.parameters}
    inline_file = scratch / f"{spec.name}.params.yaml"
    inline_file.write_text(yaml.safe_dump({spec.fqn: {"ros__parameters": inline}}))
    cmd += ["--params-file", str(inline_file)]
    for src, dst in spec.remappings.items():
        cmd += ["-r", f"{src}:={dst}"]
    return cmd


class TextOut(Protocol):
    """Where the launcher prints: a text stream, or anything with write(str) and flush()."""

    def write(self, text: str, /) -> object: ...

    def flush(self) -> object: ...


class GraphRunner:
    """Starts the nodes of a graph, prefixes their output, stops them all together."""

    def __init__(self, graph: Graph, out: TextOut = sys.stdout, shutdown_timeout: float = 10.0) -> None:
        self.graph = graph
        self.out = out
        self.shutdown_timeout = shutdown_timeout
        self.procs: dict[str, subprocess.Popen] = {}
        self.respawns: dict[str, int] = {}  # node name -> times it was started again
        self._cmds: dict[str, list[str]] = {}
        self._stop_requested = False
        self._sel = selectors.DefaultSelector()
        self._width = max(len(n.name) for n in graph.nodes)

    def say(self, msg: str) -> None:
        print(f"[launch] {msg}", file=self.out, flush=True)

    def request_stop(self, signum: int = signal.SIGINT, _frame: object = None) -> None:
        if not self._stop_requested:
            self.say(f"received {signal.Signals(signum).name}, stopping the graph")
        self._stop_requested = True

    def start(self, scratch: Path) -> None:
        # Resolve every command first, so that a bad entry starts nothing.
        cmds = [node_command(spec, self.graph.use_sim_time, scratch) for spec in self.graph.nodes]
        for spec, cmd in zip(self.graph.nodes, cmds):
            self._cmds[spec.name] = cmd
            self._spawn(spec)

    def _spawn(self, spec: NodeSpec) -> None:
        proc = subprocess.Popen(self._cmds[spec.name], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                env={**os.environ, "RCUTILS_COLORIZED_OUTPUT": "0", **spec.env})
        self.procs[spec.name] = proc
        assert proc.stdout is not None          # stdout=PIPE
        os.set_blocking(proc.stdout.fileno(), False)
        self._sel.register(proc.stdout, selectors.EVENT_READ, spec.name)
        again = f", respawn {self.respawns[spec.name]}" if self.respawns.get(spec.name) else ""
        where = f", network namespace {spec.netns}" if spec.netns else ""
        self.say(f"started {spec.fqn} ({spec.package}/{spec.executable}, pid {proc.pid}{where}{again})")

    def _pump(self, timeout: float) -> None:
        """Copy whatever the nodes printed, a line at a time, with the node name in front."""
        for key, _ in self._sel.select(timeout):
            try:
                data = cast(IO[bytes], key.fileobj).read()     # a node's stdout, registered in _spawn
            except (OSError, ValueError):
                data = b""
            if not data:
                self._sel.unregister(key.fileobj)
                continue
            for line in data.decode(errors="replace").splitlines():
                print(f"[{key.data:<{self._width}}] {line}", file=self.out, flush=True)

    def run(self) -> int:
        """Run until a node exits or a stop is requested; return the launcher's exit code."""
        with tempfile.TemporaryDirectory(prefix=f"clseg-{self.graph.name}-") as scratch:
            failed: str | None = None
            ended: str | None = None
            reported: set[str] = set()
            due: dict[str, float] = {}  # respawning nodes -> when to start them
            clean_dead_shared_memory(self.say)
            try:
                self.start(Path(scratch))
            except BaseException:
                self.stop()
                raise
            while not self._stop_requested and ended is None:
                self._pump(0.1)
                for spec in self.graph.nodes:
                    if spec.name in due:
                        if time.monotonic() >= due[spec.name]:
                            del due[spec.name]
                            self._pump(0.0)  # the dead process's last lines first
                            self._spawn(spec)
                        continue
                    code = self.procs[spec.name].poll()
                    if code is None or spec.name in reported:
                        continue
                    if code < 0:             # killed: its participant's shared memory is still there
                        clean_dead_shared_memory(self.say)
                    if spec.respawn:
                        self.respawns[spec.name] = self.respawns.get(spec.name, 0) + 1
                        due[spec.name] = time.monotonic() + spec.respawn_delay
                        self.say(f"node {spec.fqn} exited with code {code}{describe_signal(code)}; respawning it "
                                 f"in {spec.respawn_delay:.1f} s (respawn {self.respawns[spec.name]})")
                        continue
                    if not spec.required:
                        reported.add(spec.name)
                        self.say(f"optional node {spec.fqn} exited with code {code}; the graph goes on")
                        continue
                    ended = spec.name
                    if code == 0:
                        self.say(f"node {spec.fqn} finished (exit code 0); stopping the graph")
                    else:
                        failed = spec.name
                        self.say(f"error: node {spec.fqn} died with exit code {code}"
                                 f"{describe_signal(code)}; stopping the graph")
                    break
            self.stop()
            if failed:
                self.say(f"graph '{self.graph.name}' failed: node '{failed}' died")
                return 1
            unclean = [n for n, p in self.procs.items() if p.returncode not in (0, -signal.SIGINT)]
            if any(p.returncode < 0 for p in self.procs.values()):
                clean_dead_shared_memory(self.say)
            if unclean:
                self.say(f"nodes that did not stop cleanly: {', '.join(unclean)}")
                return 1
            self.say(f"graph '{self.graph.name}' stopped")
            return 0

    def stop(self) -> None:
        """SIGINT to every running node, SIGTERM after the timeout, SIGKILL as the last resort."""
        for sig, wait in ((signal.SIGINT, self.shutdown_timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            alive = [(n, p) for n, p in self.procs.items() if p.poll() is None]
            if not alive:
                break
            if sig != signal.SIGINT:
                self.say(f"{', '.join(n for n, _ in alive)} still running, sending {sig.name}")
            if sig == signal.SIGTERM:
                # The nodes print where every thread is (runtime.node: faulthandler on SIGUSR1): a node
                # that ignored SIGINT is most likely stuck in C code, which no Python handler reaches.
                # Only the node itself: a child of it would die of SIGUSR1's default action.
                self.say("their stacks (SIGUSR1):")
                _send(alive, signal.SIGUSR1, os.kill)
                self._pump(0.5)
            _send(alive, sig, os.killpg)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.poll() is None for _, p in alive):
                self._pump(0.05)
        self._pump(0.0)
        for name, p in self.procs.items():
            p.wait()
            if p.stdout:
                p.stdout.close()


def _send(procs: list[tuple[str, subprocess.Popen]], sig: int, kill: Callable[[int, int], None]) -> None:
    """`kill(pid, sig)` (os.kill: the process, os.killpg: its process group) for each process still there."""
    for _, p in procs:
        try:
            kill(p.pid, sig)
        except ProcessLookupError:
            pass


def clean_dead_shared_memory(say: Callable[[str], None]) -> None:
    """`fastdds shm clean` (see the module docstring), its summary in one line; nothing where the tool
    is not installed."""
    tool = shutil.which("fastdds")
    if tool is None:
        return
    try:
        r = subprocess.run([tool, "shm", "clean"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        say(f"warning: fastdds shm clean failed: {exc}")
        return
    if r.returncode != 0:
        say(f"warning: fastdds shm clean exited {r.returncode}: {(r.stderr or r.stdout).strip()[-300:]}")
        return
    say("fastdds shm clean: " + ", ".join(line.strip() for line in r.stdout.splitlines()[1:] if line.strip()))


def describe_signal(code: int) -> str:
    if code < 0:
        try:
            return f" (killed by {signal.Signals(-code).name})"
        except ValueError:
            return ""
    return ""


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While active, SIGTERM raises KeyboardInterrupt in the main thread as Ctrl-C does, so that a caller
    running a graph in a thread (`./clseg eval`, the whole-graph benchmarks) stops its nodes on the way
    out. Python's default SIGTERM ends the process at once, and the nodes, in sessions of their own,
    would keep running. Outside the main thread it does nothing (only there can handlers be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt("SIGTERM")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def launch(graph_file: Path, out: TextOut = sys.stdout) -> int:
    """Entry point of `./clseg launch`: run a graph until Ctrl-C, SIGTERM or a node exits."""
    try:
        graph = load_graph(graph_file)
        runner = GraphRunner(graph, out=out)
        signal.signal(signal.SIGINT, runner.request_stop)
        signal.signal(signal.SIGTERM, runner.request_stop)
        return runner.run()
    except GraphError as exc:
        print(f"[launch] error: {exc}", file=out, flush=True)
        return 2
