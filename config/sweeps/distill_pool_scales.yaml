description: "Distill's per-view pixel pool and scales per iteration against the final metrics, 3 distill seeds each (everything upstream reused)"
mode: zip
parameters:
  distill.pixel_pool_per_view: [8192, 8192, 8192, 4096, 4096, 4096, 4096, 4096, 4096]
  distill.scales_per_iter: [10, 10, 10, 10, 10, 10, 8, 8, 8]
  distill.seed: [0, 1, 2, 0, 1, 2, 0, 1, 2]
