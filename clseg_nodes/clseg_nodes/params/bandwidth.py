"""Parameters of clseg_nodes/bandwidth."""
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("bandwidth", [
    Param("topics", [""], "Topics to count (required)", read_only=True),
    Param("output", "", "JSON file of the totals ('' = none)", read_only=True,
          doc="Rewritten every report and at exit: `{topic: {type, messages, bytes, arrivals_s}}`, arrivals in "
              "CLOCK_MONOTONIC seconds."),
    Param("report_period", 5.0, "Seconds between log lines with the rates (0 = off)", range=(0.0, 3600.0)),
    Param("depth", 100, "QoS history depth of each (reliable) subscription", read_only=True, range=(1, 10000)),
])
