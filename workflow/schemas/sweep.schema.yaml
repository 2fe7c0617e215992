$schema: https://json-schema.org/draft/2020-12/schema
description: A sweep, config/sweeps/<name>.yaml (`snakemake results/{ds}/sweeps/<name>.tsv`). Each row is a variant
  of the dataset; pointgs_stages.pipeline.sweeps expands the rows and checks that every parameter is a key of
  config.yaml.
type: object
additionalProperties: false
required: [parameters]
properties:
  description:
    type: string
    description: what the sweep measures, shown with its table and plot
  mode:
    type: string
    enum: [grid, zip]
    default: grid
    description: "`grid` crosses the value lists, `zip` pairs them (lists of one length)"
  baseline:
    type: boolean
    default: false
    description: also gather each row's baseline metrics (results/{variant}/baseline/miou.json)
  parameters:
    type: object
    minProperties: 1
    description: "<stage>.<key> -> a value or a list of values"
    additionalProperties:
      anyOf:
        - type: array
          minItems: 1
        - not: {type: array}
