description: "Spread caused by the group stage's seed alone (everything upstream reused, downstream seeds fixed)"
parameters:
  group.seed: [0, 1, 2]
