"""Parameters of clseg_nodes/segmentation."""
from clseg_core.common.paths import ROOT, SHIPPED_CHECKPOINT
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("segmentation", [
    Param("checkpoint", str(SHIPPED_CHECKPOINT), "Initial weights (.safetensors; default: the shipped checkpoint)",
          read_only=True, shown_default=str(SHIPPED_CHECKPOINT.relative_to(ROOT))),
    Param("input_height", 240, "Network input height (0 = image size)", read_only=True, range=(0, 4096)),
    Param("input_width", 320, "Network input width (0 = image size)", read_only=True, range=(0, 4096)),
    Param("device", "cpu", "Torch device: 'cpu', 'cuda' or 'cuda:N'", read_only=True,
          doc="`cuda` falls back to the CPU with a warning where there is none."),
    Param("threads", 1, "Intra-op threads", read_only=True, range=(1, 64)),
    Param("k", 3, "Classes per pixel in the probabilities", read_only=True, range=(1, 40)),
    Param("output_scale", 0.25, "Top-k resolution as a fraction of the network input", read_only=True,
          range=(0.05, 1.0),
          doc="`segmentation/probabilities` is published on that grid (80x60 for 320x240; its `height` / `width`, "
              "consumers sample it nearest, see `ClassProbabilities.msg`); the labels are nearest-upsampled to the "
              "image. The top-k over 40 classes costs more CPU than the network at full resolution; 0.25 costs "
              "0.1 points of source accuracy against 1.0 (`./clseg bench output_scale`)."),
    Param("backend", "auto", "Inference backend", read_only=True, choices=("auto", "torch", "onnxruntime"),
          doc="`auto` = onnxruntime on the CPU with a fixed input size (the same labels as torch, about twice the "
              "frames/s; a hot swap re-exports the network, about a second), torch otherwise (`cuda`, input size "
              "0 = image size)."),
    Param("hmac_key", "", "Key file or environment variable name; require signed checkpoints ('' = off)",
          read_only=True),
    Param("ack_frames", False, "Acknowledge every frame on frame_acks"),
    Param("report_period", 10.0, "Seconds between reports", range=(0.1, 3600.0)),
    Param("swap_policy", "interval", "Which published checkpoints are swapped in", read_only=True,
          choices=("interval", "task_end"),
          doc="`interval`: every one (the trainer's intermediate `checkpoint_interval` ones too; live use). "
              "`task_end`: only a task's final weights and manual saves (the checkpoint's metric `task_end` is 1; "
              "checkpoints without that metric are taken), so that where the training thread happens to be when a "
              "frame arrives cannot change an evaluation. `./clseg eval` sets `task_end`."),
])
