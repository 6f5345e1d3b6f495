# Parameters of the bag player (clseg_nodes/player); see docs/nodes/player.md.
/**:
  ros__parameters:
    rate: 1.0
    loop: false
    start_offset: 0.0
    start_delay: 1.0
    end_delay: 0.5
    publish_clock: true
    lockstep: false
    lockstep_topic: /camera/color/image_raw
    lockstep_timeout: 30.0
    task_id: 1
