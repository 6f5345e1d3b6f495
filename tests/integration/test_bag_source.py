"""Recordings as users bring them (clseg_tools.broken_bags): every variant reads in full or fails
with an error that names the problem; the player plays every readable message and reports, per
topic, what it could not play."""
from __future__ import annotations

import pytest

from bag_fixtures import write_random_bag
from clseg_core.io.bag_io import BagError, open_reader, read_frames
from clseg_core.io.bag_tools import compare, info
from clseg_tools import broken_bags
from ros_helpers import graph_file, launched, play_and_record

N_FRAMES = 10
FULL = ["reference_mcap", "sqlite3", "qos_mismatch_mcap", "qos_mismatch_sqlite3", "split_mcap", "split_sqlite3",
        "bare_mcap_folder", "bare_db3_file", "legacy_types_sqlite3", "zstd_file", "zstd_message", "zstd_chunks_mcap"]


@pytest.fixture(scope="module")
def variants(tmp_path_factory):
    root = tmp_path_factory.mktemp("variants")
    src = write_random_bag(root / "src", n=N_FRAMES)
    return src, {name: broken_bags.make(name, src, root) for name in broken_bags.VARIANTS if name != "truncated_mcap"}


@pytest.mark.parametrize("name", FULL)
def test_every_message_is_read(variants, name):
    src, made = variants
    diff = compare(src, made[name])
    assert diff.identical, diff.summary()
    assert len(list(read_frames(made[name]))) == N_FRAMES
    summary = info(made[name])
    assert all(t.readable == t.expected for t in summary.topics.values()), "\n".join(summary.lines())


def test_what_the_rosbags_reader_alone_misses_is_read(variants):
    """The cases that defeat rosbags' QoS-exact matching (the reason bag_source exists)."""
    from rosbags.rosbag2 import Reader
    _src, made = variants
    for name in ("qos_mismatch_mcap", "qos_mismatch_sqlite3", "split_mcap"):
        r = Reader(made[name])
        r.open()
        plain = sum(1 for _ in r.messages())
        r.close()
        with open_reader(made[name]) as b:
            assert sum(1 for _ in b.messages()) == b.message_count > plain, name


def test_shortfalls_are_named(variants):
    _src, made = variants
    over = info(made["overclaiming_metadata"])
    assert all(t.shortfall == 5 for t in over.topics.values())
    assert any("5 claimed messages cannot be read" in line for line in over.lines())
    missing = info(made["split_missing_file"])
    assert any("missing" in n for n in missing.notes) and sum(t.shortfall for t in missing.topics.values()) > 0
    unknown = info(made["unknown_type"])
    assert "acme_msgs/msg/Widget" in {t.msgtype for t in unknown.topics.values()}
    assert info(made["empty"]).topics and not any(t.readable for t in info(made["empty"]).topics.values())


def test_truncated_and_absent_bags_get_clear_errors(variants, tmp_path):
    src, _ = variants
    bad = broken_bags.make("truncated_mcap", src, tmp_path)
    with pytest.raises(BagError, match=r"cannot be opened.*bag repair"):
        open_reader(bad)
    with pytest.raises(BagError, match="does not exist"):
        open_reader(tmp_path / "nope")
    (tmp_path / "notabag").mkdir()
    with pytest.raises(BagError, match=r"neither metadata.yaml nor a \.mcap / \.db3"):
        open_reader(tmp_path / "notabag")


@pytest.mark.parametrize("name", ["qos_mismatch_mcap", "split_sqlite3", "bare_mcap_folder", "legacy_types_sqlite3"])
def test_player_plays_every_message(tmp_path, variants, name):
    src, made = variants
    out, log = play_and_record(tmp_path, made[name], lockstep=True, rate=0.0)
    diff = compare(src, out)
    assert diff.identical, diff.summary()
    assert "claimed messages published" not in log and "not playing" not in log


def _play(tmp_path, bag, **params):
    with launched(graph_file(tmp_path, {"bag": str(bag), "rate": 0.0, "start_delay": 0.0, **params}, None)) as g:
        code = g.wait(120)
    return code, g.output


def test_player_warns_of_each_topic_it_cannot_play_in_full(tmp_path, variants):
    _src, made = variants
    code, log = _play(tmp_path, made["overclaiming_metadata"])
    assert code == 0, log
    assert "/camera/depth/image_raw: 10 of 15 claimed messages published" in log, log
    code, log = _play(tmp_path, made["unknown_type"])
    assert code == 0 and "not playing" in log and "acme_msgs/msg/Widget" in log, log


def test_strict_player_fails_on_a_shortfall(tmp_path, variants):
    _src, made = variants
    code, log = _play(tmp_path, made["split_missing_file"], strict=True)
    assert code == 1 and "not played in full" in log and "strict is on" in log, log
