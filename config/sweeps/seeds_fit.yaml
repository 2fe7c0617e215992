description: "Spread caused by the fit stage's seed alone (everything upstream reused, downstream seeds fixed)"
parameters:
  fit.seed: [0, 1, 2]
