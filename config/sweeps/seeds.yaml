description: "Whole pipeline over 3 seeds (every stochastic stage's seed changed together), PointGS and the baseline"
mode: zip
baseline: true
parameters:
  fit.seed: [0, 1, 2]
  distill.seed: [0, 1, 2]
  cluster.seed: [0, 1, 2]
  align.seed: [0, 1, 2]
  group.seed: [0, 1, 2]
  baseline.seed: [0, 1, 2]
