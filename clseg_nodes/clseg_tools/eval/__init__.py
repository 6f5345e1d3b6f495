"""`./clseg eval` and `./clseg demo`'s evaluation: `cli` (the command line), `evaluate` (one bag-in /
bag-out pass through the node graph, scored against the ground truth), `outputs` (what a run recorded,
the label-free report, the example picture), `continual` (ROS-free accuracy matrices, the supervised
track, the joint reference, plots), `continual_run` (the whole continual run over its tracks and
seeds, and its report), `two_hosts` (the trainer on a second host, in network namespaces)."""
