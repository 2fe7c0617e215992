# One small synthetic room (~10k points) with small images and few iterations: what the end-to-end test runs.
# It exercises every stage of the DAG in about a minute on 2 cores; its metrics mean nothing.
tiny:
  format: synthetic
  classes: s3dis
  synthetic:
    rooms: 1
    seed: 0
    points_per_room: 10000
    preset: tiny
  overrides:
    project: {num_views: 24, width: 64, height: 64}
    fit: {iterations: 120}
    distill: {iterations: 60}
    cluster: {min_samples_count: 500}
