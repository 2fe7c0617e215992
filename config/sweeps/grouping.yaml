description: "Grouping method (handcrafted descriptors or learned across the dataset) over 3 grouping seeds, PointGS and the baseline with the same grouping"
mode: zip
baseline: true
parameters:
  group.method: [descriptors, descriptors, descriptors, learned, learned, learned]
  baseline.grouping: [descriptors, descriptors, descriptors, learned, learned, learned]
  group.seed: [0, 1, 2, 0, 1, 2]
  baseline.seed: [0, 1, 2, 0, 1, 2]
