# Incremental update of the semantic voxel map (`map_updates`, reliable), enough for a replica in
# another process to hold the same map: every block touched since the previous update, whole.
# The mapper publishes one update per frame it received (header stamp = the frame's stamp), with
# no blocks when it rejected the frame, so that a replica knows when a frame has been integrated.
#
# A block is R^3 voxels (R = block_resolution); voxel (x, y, z) of block n (row n of block_keys)
# has the flat index  n * R^3 + z * R^2 + y * R + x,  the order of tsdf and weight.
# A replica applies updates in map_version order; is_snapshot means: clear the map first (a new
# task, a reset or a loaded map).

std_msgs/Header header          # stamp of the frame this update integrated; frame_id = map frame

uint64 map_version              # frames integrated into the map so far
uint32 task_id                  # task the map belongs to
bool is_snapshot                # true: the replica must clear its map before applying this

float32 voxel_size              # edge of a voxel [m]
uint16 block_resolution         # voxels per block edge (R)
uint16 num_classes              # classes per voxel, unlabeled included

int32[] block_keys              # 3 * N block coordinates (x, y, z), in units of R * voxel_size
float32[] tsdf                  # N * R^3 truncated signed distances (in units of the truncation)
float32[] weight                # N * R^3 TSDF integration weights
uint32[] label_voxels           # M flat voxel indices (see above) of the voxels with a class distribution
float32[] class_log_probs       # M * num_classes normalised log-probabilities, row-major

# Optional lossless compression of the five arrays above, for a replica on another machine (mapper
# parameter update_compression): '' = none, the arrays are filled; 'zstd' or 'lz4' (frame format):
# the five arrays are empty and `compressed` holds them in the order block_keys, tsdf, weight,
# label_voxels, class_log_probs, each compressed on its own and preceded by its compressed length
# (uint32, little-endian). A replica holds the same map either way.
string compression
uint8[] compressed
