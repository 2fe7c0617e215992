description: "Paper sensitivity table: scale gate of the affinity features at clustering"
parameters:
  cluster.scale_gate: [0.2, 0.3, 0.4, 0.5, 0.6]
