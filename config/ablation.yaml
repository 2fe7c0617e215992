# The paper's ablation (Table 6): `snakemake -j2 results/{ds}/ablation.tsv` (+ .png), one row per line below.
# Each row is a variant of the dataset (common.smk): only what its overrides change is recomputed; an override equal
# to the dataset's own value is dropped, so the last row is the plain PointGS run.
#   path: gaussians (default) -> results/{variant}/miou.json, the 3D-GS chain;
#   path: projection          -> results/{variant}/projection/miou.json, masks on the projected point images
#                                (views.h5), labels through the visible-point index, merged across views by the
#                                same voting as cluster.method=vote (pointgs_stages.ablation.project_labels); no 3D-GS.
# cluster.method=vote labels Gaussians by direct multi-view mask voting (pointgs_stages.ablation.vote) instead of the
# affinity features (distill + HDBSCAN); its parameters are the `vote` section of config.yaml.
name: ablation
description: PointGS Table 6 (ablation of the components)
rows:
  - label: projection only (no 3D-GS)
    path: projection
    overrides: {render.consistency_check: false}
  - label: 3D-GS w/o alignment
    overrides: {cluster.method: vote, align.enabled: false, render.consistency_check: false}
  - label: + two-step ICP
    overrides: {cluster.method: vote, render.consistency_check: false}
  - label: + affinity features
    overrides: {render.consistency_check: false}
  - label: + multi-view consistency (PointGS)
    overrides: {}
