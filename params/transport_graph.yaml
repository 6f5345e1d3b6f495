# Two relays in a chain: /transport/in -> relay_a -> /transport/mid -> relay_b -> /transport/out.
# Used by the transport benchmark and the launcher tests; a template for larger graphs.
graph:
  name: transport
  use_sim_time: false
  nodes:
    - name: relay_a
      executable: relay
      params: [relay.yaml]
      parameters: {message_type: clseg_msgs/msg/ClassProbabilities}
      remappings: {input: /transport/in, output: /transport/mid}
    - name: relay_b
      executable: relay
      params: [relay.yaml]
      parameters: {message_type: clseg_msgs/msg/ClassProbabilities}
      remappings: {input: /transport/mid, output: /transport/out}
