"""The map's own parameters (SemanticMap's), shared by two nodes: the mapper builds its map from them
and the pseudo-label node its replica, which must match it block for block. Not a node's table."""
from clseg_nodes.params import Param

MAP = [
    Param("voxel_size", 0.05, "Voxel edge [m]", read_only=True, range=(0.005, 1.0)),
    Param("block_resolution", 8, "Voxels per block edge", read_only=True, range=(4, 32),
          doc="With 16 × 5 cm blocks Open3D's ray cast jumps over thin surfaces: 93.9 % instead of 99.1 % of "
              "labelled pixels hit."),
    Param("block_count", 4000, "Initial block capacity (grows)", read_only=True, range=(16, 10**7)),
    Param("truncation", 4.0, "TSDF truncation [voxels]", read_only=True, range=(1.0, 20.0)),
    Param("depth_min", 0.1, "Minimum depth [m]", read_only=True, range=(0.0, 10.0)),
    Param("depth_max", 5.0, "Maximum depth [m]", read_only=True, range=(0.1, 50.0)),
    Param("r_sub", 0, "Pixel subsampling (0 = eq. 4.4)", read_only=True, range=(0, 64),
          doc="0: round(d_voxel · f_x / Z_obj) with Z_obj = 6 m: 5 at 5 cm and 640x480 Kinect frames, 2 at 320x240."),
    Param("th_net", 0.0, "Minimum network confidence to fuse a pixel", read_only=True, range=(0.0, 1.0)),
    Param("measurement_model", "kimera", "Label measurement model", read_only=True,
          choices=("kimera", "confidence"),
          doc="`kimera`: one-hot label with a fixed `p_meas`; `confidence`: the network's top-k probabilities "
              "tempered by `confidence_weight`."),
    Param("p_meas", 0.8, "Kimera measurement probability", read_only=True, range=(0.03, 0.999)),
    Param("confidence_weight", 1.0, "Tempering of the network confidence", read_only=True,
          range=(0.0, 10.0)),
    Param("label_band", 1, "Voxels updated each side of the surface", read_only=True, range=(0, 5)),
    Param("max_translation", 0.5, "Pose jump limit between consecutive frames [m]",
          read_only=True, range=(0.0, 100.0)),
    Param("max_rotation", 30.0, "Pose jump limit between consecutive frames [deg]",
          read_only=True, range=(0.0, 360.0)),
    Param("relocalise_after", 5, "Consistent frames that accept a pose jump (0 = never)",
          read_only=True, range=(0, 1000),
          doc="A pose jump that this many consecutive, mutually consistent frames confirm is accepted as the "
              "localiser's relocalisation and logged; the frames before are rejected; a lone outlier never is "
              "fused; 0 = reject jumps for good."),
]


def map_kwargs(values: dict) -> dict:
    """SemanticMap keyword arguments from resolved `MAP` parameter values."""
    kw = {p.name: values[p.name] for p in MAP if p.name not in ("max_rotation", "r_sub")}
    return dict(kw, max_rotation_deg=values["max_rotation"], r_sub=values["r_sub"] or None)
