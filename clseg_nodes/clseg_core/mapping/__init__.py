"""The voxel semantic map (thesis 4.4), one job per module; `semantic_map.SemanticMap` composes them.

Storage is kept apart from the algorithms that read and update it (as voxblox keeps its layers apart
from its integrators and ray caster):

* storage: `grid` (the Open3D VoxelBlockGrid: TSDF, weights, the per-voxel `slot` attribute, block
  versions, and the Open3D workarounds), `classes` (the class table: per-voxel log-probabilities and
  their top-k cache, the label space);
* updates: `admission` (which frames may enter: input checks and the pose-jump gate), `measurement`
  (pixel -> voxel association and the Kimera / confidence measurement models);
* queries: `raycast` (the lookup rule and the labelled ray cast), `segments` + `priors` (the
  hindsight refinement: geometric segments and the gravity prior);
* exchange: `export` (the typed block export the mapper publishes, a replica applies and save()
  writes), `mesh` (the labelled surface mesh as arrays, for the PLY of save_map and the mapper's
  mesh topic, and its decimation to a triangle budget); `camera` (pixel rays, shared by
  measurement and ray cast).

Beside the map, on the pseudo labels ray-cast from it: `refine_2d` (the thesis' 2D refinements of a
label image: superpixels, optical flow, dense CRF), `view_label` (one view's pseudo label: ray cast, then
the 2D refinement) and `label_quality` (their label-free figures).

Import from the module that owns a name; this package re-exports nothing. No ROS imports.
"""
