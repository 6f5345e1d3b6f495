# A pseudo label for one frame, ray-cast from the semantic map (thesis 4.4, published on
# `/pseudo_labels`). Its header is the header of the frame's colour image, so that a subscriber can
# pair it with the image it labels.

std_msgs/Header header          # stamp and optical frame of the colour image it labels

uint64 frame_index              # index of the frame in the recording (RGBDFrame.frame_index)
uint32 task_id                  # task the frame belongs to (TaskEvent.task_id)
uint64 map_version              # MapBlockUpdate.map_version of the map it was ray-cast from

uint8 mode                      # how it was made, one of:
uint8 MODE_ONLINE = 0           #   ray-cast against the map built up to this frame
uint8 MODE_HINDSIGHT = 1        #   ray-cast against the final map of the task (as in the thesis)
uint32 task_label_count         # hindsight: how many hindsight labels this task's pass publishes in
                                # all, so that a subscriber knows when it holds them all (the trainer
                                # trains then); 0 for online labels

sensor_msgs/Image label         # mono8 NYU40 class id per pixel; 0 = unlabeled (no hit, or
                                # confidence below th_repro): ignored in training
sensor_msgs/Image confidence    # 32FC1, re-projected probability of the label's class in [0, 1];
                                # 0 where unlabeled
ClassProbabilities top_k        # top-3 classes and probabilities of the voxel each ray hit (after
                                # the hindsight refinement, when it is on)
sensor_msgs/Image segment_confidence  # 32FC1, probability of the label's class in the pooled
                                # distribution of the geometric segment the ray hit (hindsight
                                # refinement, clseg_core/mapping/segments.py); empty (0 x 0) when the
                                # refinement is off or for online labels; 0 off any segment

float32 labelled_ratio          # fraction of pixels with a label (not 0), in [0, 1]
float32 th_repro                # confidence threshold that was applied

# How well the map explains the frame's own measured depth (a label-free quality figure; online
# labels only, NaN for hindsight labels and where no pixel has both depths):
float32 depth_error_median      # median |ray-cast depth - measured depth| [m] over pixels with both
float32 depth_inlier_ratio      # share of those pixels within 5 cm
float32 raycast_ms              # time of the ray cast + class lookup for this label
