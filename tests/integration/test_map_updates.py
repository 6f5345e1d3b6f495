"""MapBlockUpdate conversions: a replica fed compressed updates (zstd, lz4) holds the same map as one fed
raw updates, through real serialised messages; a corrupt or unknown payload is a ConversionError that
says so."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import MapBlockUpdate
from clseg_nodes.conversions.core import ConversionError
from clseg_nodes.conversions.map import export_from_msg, update_msg


@pytest.fixture(scope="module")
def scene():
    frames = list(generate_scene("source_a", 1, 12, 160, 120))
    smap, updates = SemanticMap(voxel_size=0.05, block_count=2000), []
    for f in frames:
        version = smap.version
        smap.integrate(f, labels=f.labels)
        updates.append(smap.export_blocks(smap.blocks_touched_since(version)))
    return frames, smap, updates


@pytest.mark.parametrize("compression", ["", "zstd", "lz4"])
def test_a_replica_of_compressed_updates_is_the_same_map(scene, compression):
    frames, smap, updates = scene
    replica = SemanticMap(voxel_size=0.05, block_count=2000)
    raw_bytes = sent_bytes = 0
    for export in updates:
        wire = serialize_message(update_msg(export, Header(frame_id="map"), 1, False, compression=compression))
        sent_bytes += len(wire)
        raw_bytes += len(serialize_message(update_msg(export, Header(frame_id="map"), 1, False)))
        got = export_from_msg(deserialize_message(wire, MapBlockUpdate))
        for name in ("block_keys", "tsdf", "weight", "label_voxels", "label_logp"):
            assert np.array_equal(got[name], export[name]), name
        replica.apply_blocks(got)
    if compression:
        assert sent_bytes < raw_bytes / 3, (sent_bytes, raw_bytes)
    for f in frames[::4]:
        a = smap.raycast(f.K, f.T_map_camera, f.width, f.height)
        b = replica.raycast(f.K, f.T_map_camera, f.width, f.height)
        assert np.array_equal(a.labels, b.labels) and np.array_equal(a.top_k_ids, b.top_k_ids)
        assert np.allclose(a.top_k_probs, b.top_k_probs, rtol=0, atol=1e-6)  # summed in another row order


def test_a_corrupt_or_unknown_payload_is_named(scene):
    _frames, _smap, updates = scene
    msg = update_msg(updates[-1], Header(frame_id="map"), 1, False, compression="zstd")
    truncated = MapBlockUpdate(compression="zstd", compressed=bytes(msg.compressed)[:-100], map_version=7,
                               block_resolution=8, num_classes=msg.num_classes)
    with pytest.raises(ConversionError, match="map update 7: its zstd payload is corrupt or truncated"):
        export_from_msg(truncated)
    unknown = MapBlockUpdate(compression="brotli", compressed=b"x", map_version=7)
    with pytest.raises(ConversionError, match="unknown compression 'brotli'"):
        export_from_msg(unknown)
    with pytest.raises(ValueError, match="unknown map update compression"):
        update_msg(updates[-1], Header(frame_id="map"), 1, False, compression="brotli")
