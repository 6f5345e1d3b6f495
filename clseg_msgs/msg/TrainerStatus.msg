# Progress of the background replay trainer (`trainer/status`), published on a period.

std_msgs/Header header

uint32 task_id            # task being trained
string state              # "idle", "collecting", "training" or "publishing"
uint64 step               # optimizer steps since the start of the run
float32 loss              # mean training loss over the last status period
uint64 samples_seen       # (image, label) pairs received for the current task
uint64 buffer_size        # samples held in the replay buffer, all tasks
uint64 buffer_bytes       # memory the replay buffer uses [bytes]
float32 images_per_second # training throughput over the last status period
uint64 checkpoint_version # version of the last checkpoint published
int64 last_task_done       # last task whose training finished (its checkpoint is out); -1 = none
