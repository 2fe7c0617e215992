# One small synthetic room (~10k points) with small images and few iterations: what the end-to-end test runs.
# It exercises every stage of the DAG (one part; multi-part merging is covered by the transfer tests) in a few
# minutes on 2 cores;
# its metrics mean little.
tiny:
  format: synthetic
  classes: s3dis
  synthetic:
    rooms: 1
    seed: 0
    points_per_room: 10000
    preset: tiny
  overrides:
    partition: {mode: none}
    project: {num_views: 16, width: 64, height: 64}
    fit: {iterations: 60, densify_from: 20, densify_until: 50, densify_every: 15}
    distill: {iterations: 30, pixels_per_iter: 256, pixel_pool_per_view: 2048}
    cluster: {min_samples_count: 500, min_cluster_size: 10}
    group: {learned: {steps_per_round: 20, max_train_voxels: 5000, kmeans_init: 100}}
