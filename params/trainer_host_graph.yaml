# The trainer host's half of a graph split over two machines (docs/two_hosts.md); the robot runs
# params/robot_graph.yaml. Set device: cuda where this host has a GPU.
graph:
  name: trainer_host
  use_sim_time: true
  nodes:
    - name: trainer
      executable: trainer
      params: [trainer.yaml]
      parameters: {output_dir: runs/trainer, pretrain_bag: bags/sample/source}
