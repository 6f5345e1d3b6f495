"""Parameters of clseg_nodes/player."""
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("player", [
    Param("bag", "", "Bag directory or .mcap / .db3 file (required)", read_only=True),
    Param("rate", 1.0, "Playback speed factor (0 = as fast as possible)", range=(0.0, 1000.0)),
    Param("loop", False, "Start again at the end"),
    Param("topics", [""], "Topics to play ([] = all)", read_only=True),
    Param("strict", False, "Fail (exit 1) when any recorded message cannot be played", read_only=True,
          doc="Otherwise a warning names each topic that played fewer messages than the recording claims, and why."),
    Param("start_offset", 0.0, "Seconds of the bag to skip", range=(0.0, 1e7)),
    Param("start_delay", 1.0, "Seconds to wait before playing", range=(0.0, 600.0)),
    Param("wait_for_subscribers", False, "Wait (up to 60 s) until every played topic has a subscriber"),
    Param("wait_for_topics", [""], "Topics that need a subscriber before playing (up to 60 s)", read_only=True),
    Param("wait_for_nodes", [""], "Nodes that must be up before playing (up to 120 s)", read_only=True,
          doc="Up = in the graph with topics of their own, i.e. constructed (clseg nodes advertise last)."),
    Param("end_delay", 0.5, "Seconds to wait after the last message before exiting", range=(0.0, 600.0),
          doc="Counted from when every reliable subscriber has acknowledged the last message."),
    Param("publish_clock", True, "Publish /clock with the bag time"),
    Param("lockstep", False, "Wait for frame acknowledgements",
          doc="Each frame (a message of `lockstep_topic`) is published only after every node in `lockstep_nodes` "
              "has acknowledged the previous one on `frame_acks`."),
    Param("lockstep_topic", "/camera/color/image_raw", "Topic whose messages are frames"),
    Param("lockstep_nodes", [""], "Nodes that acknowledge each frame"),
    Param("lockstep_timeout", 30.0, "Seconds to wait for an acknowledgement (then it goes on with a warning)",
          range=(0.1, 3600.0)),
    Param("task_id", 1, "Task id when the bag has no task events", range=(0, 2**31 - 1)),
    Param("task_name", "", "Task name when the bag has no task events ('' = bag name)"),
    Param("task_gate_topic", "", "TrainerStatus topic to wait on after each task ('' = none)", read_only=True,
          doc="E.g. `/trainer/status`: after each task's end event the player waits until a "
              "`clseg_msgs/TrainerStatus` there reports the task trained (`last_task_done`), so that the next "
              "task is segmented by the adapted network (the closed-loop evaluation)."),
    Param("task_gate_timeout", 7200.0, "Seconds to wait for the trainer", range=(0.0, 1e6)),
    Param("weights_gate_topic", "", "UInt64 weights version topic to wait on after the trainer (task_gate_topic)",
          read_only=True,
          doc="E.g. `/segmentation/weights_version`: then also wait (60 s at most) until the `std_msgs/UInt64` "
              "there shows the checkpoint version the trainer reported with the task, i.e. until the "
              "segmentation node runs the new weights (an onnxruntime swap re-exports the network, about 2 s; "
              "frames sent meanwhile would be segmented by the old weights, a timing leak into the evaluation)."),
])
