description: "Spread caused by the cluster stage's seed alone (everything upstream reused, downstream seeds fixed)"
parameters:
  cluster.seed: [0, 1, 2]
