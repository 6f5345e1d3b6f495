# Parameters of the recorder (clseg_nodes/recorder); see docs/nodes/recorder.md.
/**:
  ros__parameters:
    flush_period: 1.0
    discovery_period: 1.0
