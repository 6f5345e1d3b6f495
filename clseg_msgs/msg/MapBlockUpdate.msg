# Incremental update of the semantic voxel map (`map_updates`, reliable), enough for a replica in
# another process to hold the same map: every block touched since the previous update, whole.
#
# A block is block_resolution^3 voxels; voxel (x, y, z) of block n is at flat index
#   n * R^3 + z * R^2 + y * R + x        (R = block_resolution)
# A replica applies updates in map_version order; a gap means it must ask for a full snapshot
# (is_snapshot) by resetting.

std_msgs/Header header          # stamp of the last integrated frame; frame_id = map frame

uint64 map_version              # number of frames integrated into the map so far
uint32 task_id                  # task the map belongs to
bool is_snapshot                # true: the replica must clear its map before applying this

float32 voxel_size              # edge of a voxel [m]
uint16 block_resolution         # voxels per block edge (R)
uint16 num_classes              # classes per voxel, unlabeled included

int32[] block_keys              # 3 * N block coordinates (x, y, z), in units of R * voxel_size
float32[] tsdf                  # N * R^3 truncated signed distances [m]
float32[] weight                # N * R^3 TSDF integration weights
float32[] class_log_probs       # N * R^3 * num_classes per-voxel log-probabilities (unnormalised)
