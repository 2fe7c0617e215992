description: "Distill's pair blocks (pairs within random blocks of an iteration's pixels) at smaller budgets, against the final metrics, 3 distill seeds each (everything upstream reused)"
mode: zip
parameters:
  distill.iterations: [500, 500, 500, 500, 500, 500]
  distill.pixels_per_iter: [1000, 1000, 1000, 500, 500, 500]
  distill.pair_block_size: [250, 250, 250, 250, 250, 250]
  distill.pixel_pool_per_view: [4096, 4096, 4096, 4096, 4096, 4096]
  distill.lr: [0.005, 0.005, 0.005, 0.005, 0.005, 0.005]
  distill.seed: [0, 1, 2, 0, 1, 2]
