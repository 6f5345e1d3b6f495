# Per-pixel class probabilities of one image, reduced to the k most likely classes.
#
# Published by the segmentation node on `segmentation/probabilities` with the same header as the
# colour image it was computed from. The full softmax over all classes is too large for a topic
# (40 x 640 x 480 floats = 49 MB), the top-k keeps what the mapper and the trainer need.
#
# Layout: rank-major planes. For rank r (0 = most likely), row v, column u the flat index is
#   i = r * height * width + v * width + u
# so `class_ids[0:height*width]` is the argmax label image.
#
# The grid may be coarser than the image it was computed from (the segmentation node publishes it
# at its top-k resolution, output_scale x the network input): it covers the whole image, and image
# pixel (u, v) of an image_width x image_height image reads grid cell
#   (u * width // image_width, v * height // image_height)   (nearest neighbour).

std_msgs/Header header        # stamp and optical frame of the source colour image

uint32 height                 # rows of the probability image [pixels]
uint32 width                  # columns of the probability image [pixels]
uint8 k                       # number of ranks stored per pixel (1..num_classes)
uint16 num_classes            # classes the network predicts, unlabeled included (NYU40: 41)

# Class id per rank and pixel (NYU40 ids, 0 = unlabeled), k * height * width values.
uint8[] class_ids

# Probability per rank and pixel, fixed point: p = probabilities[i] / 65535.0 (resolution 1.5e-5).
# Same layout as class_ids. Ranks are sorted: probabilities of rank r >= those of rank r + 1.
uint16[] probabilities

uint16 PROBABILITY_SCALE = 65535
