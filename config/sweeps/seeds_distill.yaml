description: "Spread caused by the distill stage's seed alone (everything upstream reused, downstream seeds fixed)"
parameters:
  distill.seed: [0, 1, 2]
