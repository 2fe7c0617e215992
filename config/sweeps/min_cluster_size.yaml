description: "Paper sensitivity table: HDBSCAN min_cluster_size"
parameters:
  cluster.min_cluster_size: [20, 15, 10, 5]
