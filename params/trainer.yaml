# Parameters of the replay trainer (clseg_nodes/trainer) as `./clseg eval` and `./clseg demo` run it
# on 2 CPU cores; see docs/nodes/trainer.md. The node's own defaults are the thesis's (25 epochs per task
# at the full training size), which take about an hour per task on such a machine.
/**:
  ros__parameters:
    label_source: pseudo_label
    pseudo_label_mode: hindsight
    min_confidence: 0.7         # train only on map labels at least 70 % of the views agree on (bench adapt)
    budget_epochs: 0.0
    budget_steps: 300          # optimizer steps per task (batch 8: 2400 images; 300 against 150: bench adapt, tune_night)
    budget_seconds: 0.0
    batch_size: 8
    lr_max: 0.003              # a fine-tuning step: 0.05 (the pre-training peak) wrecks the network (bench adapt)
    lr_start: 1.0e-5
    pct_start: 0.3
    momentum: 0.9
    weight_decay: 4.0e-5
    freeze_bn: true            # keep the pre-training BatchNorm statistics
    distill_lambda: 1.0        # KL to the anchor network (below)
    distill_pixels: unlabelled # ... only where no confident pseudo label is: there the label alone is learned (bench adapt, tune_night)
    merge: 0.7                 # keep 70 % of a task's weight change: halves what adapting costs other rooms (bench adapt)
    anchor: initial            # distil and merge towards the pre-trained network, not the last room's (bench adapt --sequence)
    input_height: 240
    input_width: 320
    crop_height: 160           # random 160x224 crops: twice the images/s of full 240x320 frames
    crop_width: 224
    buffer_task_dependent: true
    buffer_size: P-10
    buffer_fill: random
    buffer_sampling: adaptive
    replay_ratio: 0.2
    replay_augment: true
    replay_label_type: stored
    teacher_lambda: 1.0
    checkpoint_interval: 50
    settle_time: 10.0
    min_samples: 4
    guard_size: 16             # frames per task never trained on; they judge the new weights
    accept_max_drop: 0.02      # earlier tasks' guard frames may lose at most 2 points
    accept_min_gain: 0.0       # the task's own guard frames must not agree less with its labels
    threads: 2
    seed: 0
    status_period: 2.0
