description: "Distill's compute budget (iterations x pixels per iteration, learning rate) against the final metrics, 3 distill seeds each (everything upstream reused)"
mode: zip
parameters:
  distill.iterations: [1000, 1000, 1000, 500, 500, 500, 400, 400, 400, 250, 250, 250, 500, 500, 500]
  distill.pixels_per_iter: [1000, 1000, 1000, 500, 500, 500, 700, 700, 700, 1000, 1000, 1000, 500, 500, 500]
  distill.pixel_pool_per_view: [16384, 16384, 16384, 4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096]
  distill.lr: [0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.0025, 0.005, 0.005, 0.005]
  distill.seed: [0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2]
