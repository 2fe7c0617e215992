# The embedded default dataset: procedural indoor rooms in the S3DIS layout (all 13 S3DIS classes), made by
# pointgs_stages.datasets.synthetic, deterministic by seed. No download needed.
demo:
  format: synthetic
  classes: s3dis
  synthetic:
    rooms: 3
    seed: 0
    points_per_room: 100000
    preset: default
