"""Parameters of clseg_nodes/recorder."""
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("recorder", [
    Param("output", "", "Bag directory to create (required; must not exist)", read_only=True),
    Param("topics", [""], "Topics to record ([] = every topic in the graph, looked for on a period)", read_only=True),
    Param("exclude", ["/rosout", "/parameter_events"], "Topics never recorded", read_only=True),
    Param("flush_period", 1.0, "Seconds between flushes to disk (what a crash can lose at most)", range=(0.05, 60.0)),
    Param("discovery_period", 1.0, "Seconds between looks for new topics", range=(0.05, 60.0)),
    Param("compression", "none", "MCAP chunk compression", read_only=True, choices=("none", "zstd"),
          doc="`zstd` is what rosbag2's `zstd_fast` storage preset does (the rosbags writer compresses MCAP "
              "chunks with zstd only); `./clseg eval` records with `zstd`."),
    Param("queue_depth", 100, "Subscription queue per topic (latched topics keep 1)", read_only=True,
          range=(1, 100000)),
    Param("ack_topic", "", "Acknowledge every message recorded on this topic on frame_acks ('' = none)",
          read_only=True, doc="So that a lockstep player waits for the recorder (bag-in / bag-out runs that must lose "
                              "nothing)."),
])
