$schema: "https://json-schema.org/draft/2020-12/schema"
description: one dataset declared in config/datasets/<name>.yaml
type: object
additionalProperties: false
properties:
  format:
    type: string
    enum: [synthetic, s3dis, s3dis_npy, scannet, ply]
    description: >-
      synthetic = the procedural generator (written in the S3DIS layout); s3dis = Stanford3dDataset_v1.2
      Annotations layout; s3dis_npy = per-room coord.npy/color.npy/segment.npy; scannet = ScanNet v2 scans;
      ply = a folder of the user's own PLY clouds (x y z red green blue [label]).
  root:
    type: string
    description: dataset folder; "{key}" is replaced by the top-level config value of that key (e.g. s3dis_root)
  scenes:
    description: scene ids, a glob over ids (e.g. "Area_5_*"), or (scannet) a split file path
    oneOf:
      - type: string
      - type: array
        items: {type: string}
  classes:
    description: class set (s3dis, scannet20) or an explicit list of class names in id order
    oneOf:
      - type: string
        enum: [s3dis, scannet20]
      - type: array
        items: {type: string}
        minItems: 2
    default: s3dis
  label_property:
    type: string
    description: (format ply) the integer vertex property holding ground-truth class ids
  synthetic:
    type: object
    additionalProperties: false
    properties:
      rooms: {type: integer, minimum: 1}
      seed: {type: integer}
      points_per_room: {type: integer, minimum: 3000}  # datasets.synthetic.generate.MIN_POINTS_PER_ROOM
      preset: {type: string, enum: [default, tiny]}
  gaussians_ply:
    type: object
    description: "scene id -> a 3D-GS PLY trained elsewhere; project/fit are skipped for that scene, align registers it"
    additionalProperties: {type: string}
  overrides:
    type: object
    description: "per-dataset stage parameters, e.g. {cluster: {scale_gate: 0.3}}"
    additionalProperties: {type: object}
required: [format, classes]
