description: "Paper sensitivity table: HDBSCAN min_cluster_size (the paper's 20, 15, 10, 5 on SAGA's subset; 4x on ours, which is 4x larger)"
parameters:
  cluster.min_cluster_size: [80, 60, 40, 20]
