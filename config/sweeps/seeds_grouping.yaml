description: "Spread of the dataset-level grouping alone: the group and baseline seeds together, everything upstream reused"
mode: zip
baseline: true
parameters:
  group.seed: [0, 1, 2, 3, 4]
  baseline.seed: [0, 1, 2, 3, 4]
