"""Parameters of clseg_nodes/relay."""
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("relay", [
    Param("message_type", "", "Type to relay, e.g. sensor_msgs/msg/Image (required)", read_only=True),
    Param("reliable", True, "Reliable QoS on both sides (false: best effort)", read_only=True),
    Param("depth", 10, "QoS history depth", read_only=True, range=(1, 1000)),
    Param("report_period", 5.0, "Seconds between throughput log lines (0 = off)", range=(0.0, 3600.0)),
])
