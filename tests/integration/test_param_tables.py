"""The parameter tables (clseg_nodes/clseg_nodes/params/) are the one definition of every node
parameter: the nodes declare from them, the docs pages are generated from them, parameter files and
graphs are checked against them."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.node import Node

from clseg_core.learning.continual import ANCHORS, GUARD_SPLITS, TrainerConfig
from clseg_core.learning.replay_buffer import BufferConfig
from clseg_nodes.runtime.node import declare_table
from clseg_nodes.params import NODES, Param, ParamTable, table
from clseg_tools.eval.continual import configs_from_settings
from clseg_tools.launcher import GraphError, load_graph
from clseg_tools.node_docs import stale_pages

ROOT = Path(__file__).resolve().parents[2]
PARAMS_DIR = ROOT / "params"


def test_docs_pages_are_generated_from_the_tables():
    assert stale_pages() == [], "run ./clseg docs"


def _ros_parameters(path: Path) -> dict:
    data = yaml.safe_load(path.read_text()) or {}
    return dict(data.get("/**", {}).get("ros__parameters", {}))


@pytest.mark.parametrize("node", [n for n in NODES if (PARAMS_DIR / f"{n}.yaml").is_file()])
def test_parameter_files_name_only_known_parameters_with_allowed_values(node):
    values = _ros_parameters(PARAMS_DIR / f"{node}.yaml")
    assert values
    resolved = table(node).resolve(values)   # raises on an unknown name, a value out of range or not a choice
    assert {k: resolved[k] for k in values} == values


def test_graph_files_give_their_nodes_known_parameters():
    """Every node of every shipped graph: its parameter files and inline parameters are in its table
    (mapper.yaml is shared by the mapper and the pseudo-label node's replica: the map part)."""
    checked = 0
    for graph in sorted(PARAMS_DIR.glob("*_graph.yaml")):
        g = load_graph(graph)   # inline parameters are checked here
        for spec in g.nodes:
            if spec.executable not in NODES:
                continue
            t = table(spec.executable)
            for f in spec.params:
                names = set(_ros_parameters(f))
                if spec.executable == "pseudo_labels" and f.name == "mapper.yaml":
                    names -= set(table("mapper").params) - set(t.params)
                assert names <= set(t.params), (graph.name, spec.name, f.name, sorted(names - set(t.params)))
            checked += 1
    assert checked >= 10


def test_a_graph_with_a_misspelt_parameter_is_refused(tmp_path):
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump({"graph": {"nodes": [
        {"name": "mapper", "executable": "mapper", "parameters": {"voxel_sise": 0.05}}]}}))
    with pytest.raises(GraphError, match="voxel_sise"):
        load_graph(path)
    path.write_text(yaml.safe_dump({"graph": {"nodes": [
        {"name": "seg", "executable": "segmentation", "parameters": {"backend": "tensorrt"}}]}}))
    with pytest.raises(GraphError, match="backend must be one of"):
        load_graph(path)


def test_core_defaults_are_read_from_the_dataclasses():
    """The trainer's table takes TrainerConfig's and BufferConfig's defaults, so without any settings
    the tools build exactly the core's default configurations."""
    trainer, buffer, budget = configs_from_settings({})
    assert dataclasses.replace(trainer, jitter=TrainerConfig().jitter) == TrainerConfig()
    assert buffer == BufferConfig()
    assert budget.epochs == 25.0
    with pytest.raises(ValueError, match="lr_maxx"):
        configs_from_settings({"lr_maxx": 0.1})


def test_check_names_the_parameter_and_what_it_accepts():
    p = Param("mode", "a", "Mode", choices=("a", "b"))
    with pytest.raises(ValueError, match="mode must be one of 'a', 'b', not 'c'"):
        p.check("c")
    with pytest.raises(ValueError, match=r"rate must be in \[0.0, 2.0\]"):
        Param("rate", 1.0, "Rate", range=(0.0, 2.0)).check(3.0)
    with pytest.raises(ValueError, match="defined twice"):
        ParamTable("x", [Param("a", 1, "A"), Param("a", 2, "A")])


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


@pytest.mark.parametrize("node_name", NODES)
def test_a_node_declares_its_table_with_descriptors(ros, node_name):
    node = Node(f"table_{node_name}")
    try:
        t = table(node_name)
        values = declare_table(node, t)
        assert set(values) == set(t.params)
        for p in t:
            d = node.describe_parameters([p.name])[0]
            assert d.read_only == p.read_only, p.name
            assert p.description in d.description
            if p.range is not None and isinstance(p.default, float):
                assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == p.range
            if p.range is not None and type(p.default) is int:
                assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == p.range
            assert values[p.name] == p.default
    finally:
        node.destroy_node()


def test_a_node_refuses_a_value_its_table_does_not_allow(ros):
    node = Node("table_bad", parameter_overrides=[rclpy.parameter.Parameter("mode", value="sometimes")])
    try:
        with pytest.raises(ValueError, match="mode must be one of 'online', 'hindsight', 'both'"):
            declare_table(node, table("pseudo_labels"))
    finally:
        node.destroy_node()


def test_table_defaults_agree_with_the_core_classes():
    """The tables write the core's defaults as values (importing the core would load torch / Open3D in
    the launcher); here they must agree with the classes they stand for."""
    from clseg_core.mapping import refine_2d
    from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
    from clseg_core.sensing.keyframes import KeyframeSelector
    from clseg_core.mapping.segments import RefineConfig
    from clseg_core.sensing.odometry import RgbdOdometry
    from clseg_core.learning.replay_buffer import FILL_STRATEGIES, LABEL_TYPES, SAMPLING_STRATEGIES
    from clseg_core.mapping.semantic_map import SemanticMap
    from clseg_nodes.params import arg_default, field_default
    from clseg_nodes.params.semantic_map import MAP
    pairs = []
    for p in MAP:
        if p.name not in ("block_count", "r_sub"):   # node choices of their own (4000 blocks; 0 = eq. 4.4)
            pairs.append((p.default, arg_default(SemanticMap, "max_rotation_deg" if p.name == "max_rotation" else p.name)))
    pi, pl, tr = table("pose_intake"), table("pseudo_labels"), table("trainer")
    for name in ("voxel_size", "depth_max", "min_fitness", "track_scale", "features"):
        pairs.append((pi[f"odometry_{name}"].default, arg_default(RgbdOdometry, name)))
    for name, arg in (("translation", "min_translation_m"), ("rotation", "min_rotation_deg"),
                      ("interval", "interval_s")):
        pairs.append((pi[f"keyframe_{name}"].default, arg_default(KeyframeSelector, arg)))
    pairs += [(pl["segment_weight"].default, field_default(RefineConfig, "segment_weight")),
              (pl["prior_strength"].default, field_default(RefineConfig, "prior_strength")),
              (pl["prior_floor"].default, field_default(RefineConfig, "prior_floor")),
              (pl["prior_ceiling"].default, field_default(RefineConfig, "prior_ceiling")),
              (pl["prior_wall"].default, field_default(RefineConfig, "prior_wall")),
              (tuple(pl["up_axis"].default), field_default(RefineConfig, "up")),
              (pl["refine_2d"].choices, ("",) + tuple(refine_2d.CHOICES)),
              (tr["buffer_fill"].choices, FILL_STRATEGIES), (tr["buffer_sampling"].choices, SAMPLING_STRATEGIES),
              (tr["replay_label_type"].choices, LABEL_TYPES), (tr["guard_split"].choices, GUARD_SPLITS),
              (tr["anchor"].choices, ANCHORS),
              (table("segmentation")["checkpoint"].default, str(SHIPPED_CHECKPOINT)),
              (tr["checkpoint"].default, str(SHIPPED_CHECKPOINT))]
    for name, field in (("min_confidence", "min_confidence"), ("batch_size", "batch_size"), ("lr_max", "lr_max"),
                        ("lr_start", "lr_start"), ("pct_start", "pct_start"), ("momentum", "momentum"),
                        ("weight_decay", "weight_decay"), ("freeze_bn", "freeze_bn"),
                        ("distill_lambda", "distill_lambda"), ("merge", "merge"), ("anchor", "anchor"),
                        ("seed", "seed")):
        pairs.append((tr[name].default, field_default(TrainerConfig, field)))
    pairs.append(((tr["input_height"].default, tr["input_width"].default), field_default(TrainerConfig, "input_size")))
    for name, field in (("buffer_task_dependent", "task_dependent"), ("buffer_size", "size"), ("buffer_fill", "fill"),
                        ("buffer_sampling", "sampling"), ("replay_ratio", "replay_ratio"),
                        ("replay_augment", "augment"), ("replay_label_type", "label_type"),
                        ("teacher_lambda", "teacher_lambda")):
        pairs.append((tr[name].default, field_default(BufferConfig, field)))
    wrong = [(a, b) for a, b in pairs if a != b or type(a) is not type(b)]
    assert not wrong and len(pairs) >= 45, wrong


def test_the_tables_import_nothing_heavy():
    """The launcher checks every graph against the tables: they must not load torch, Open3D or rclpy."""
    import subprocess
    import sys
    code = ("import sys; from clseg_nodes.params import NODES, table; [table(n) for n in NODES]; "
            "heavy = [m for m in ('torch', 'open3d', 'rclpy', 'cv2', 'numpy') if m in sys.modules]; "
            "print(heavy); sys.exit(1 if heavy else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
