# Weights of the segmentation network, published by the trainer on `checkpoints` (reliable,
# transient-local, depth 1) and swapped in by the segmentation node between two frames.
#
# Weights are data, never code: `weights` is a safetensors file (no pickle). A receiver verifies
# `sha256` before it parses anything and, when signing is configured, the HMAC in `signature`.

std_msgs/Header header          # stamp of creation

string architecture             # network name and variant, e.g. "fast_scnn"; must match the receiver
uint16 num_classes              # output classes, unlabeled included (NYU40: 41)
uint64 version                  # increases with every checkpoint of a training run
uint32 task_id                  # task trained last (TaskEvent.task_id)
uint64 training_step            # optimizer steps since the start of the run

string format                   # serialisation of `weights`: "safetensors"
uint8[] weights                 # the serialised state dict
string sha256                   # hex SHA-256 of `weights`
string signature                # hex HMAC-SHA256 of `weights` with the shared key; "" = unsigned

string[] metric_names           # e.g. ["train_loss", "val_acc", "val_miou"]
float32[] metric_values         # same length as metric_names
