$schema: https://json-schema.org/draft/2020-12/schema
description: The ablation, config/ablation.yaml (`snakemake results/{ds}/ablation.tsv`, paper Table 6). Each row is a
  variant of the dataset; pointgs_stages.pipeline.sweeps expands the rows and checks that every override is a key
  of config.yaml.
type: object
additionalProperties: false
required: [rows]
properties:
  name:
    type: string
    default: ablation
    description: name of the table
  description:
    type: string
    description: what the ablation measures, shown with its table and plot
  rows:
    type: array
    minItems: 1
    items:
      type: object
      additionalProperties: false
      required: [label]
      properties:
        label:
          type: string
          description: the row's name in the table
        path:
          type: string
          enum: [gaussians, projection]
          default: gaussians
          description: "`gaussians`: the 3D-GS chain; `projection`: masks on the projected point images, no 3D-GS"
        overrides:
          type: object
          description: "<stage>.<key> -> value"
