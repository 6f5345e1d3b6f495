# Parameters of the relay node (clseg_nodes/relay); see docs/nodes/relay.md.
/**:
  ros__parameters:
    reliable: true
    depth: 10
    report_period: 5.0
