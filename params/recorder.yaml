# Parameters of the recorder (clseg_nodes/recorder); see README "recorder".
/**:
  ros__parameters:
    flush_period: 1.0
    discovery_period: 1.0
