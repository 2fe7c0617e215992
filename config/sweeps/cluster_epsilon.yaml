description: "Paper sensitivity table: HDBSCAN cluster_selection_epsilon"
parameters:
  cluster.cluster_selection_epsilon: [0.05, 0.01, 0.005, 0.001]
