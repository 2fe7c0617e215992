# PointGS: unsupervised 3D point cloud segmentation with 3D Gaussian Splatting.
#
#   snakemake -j2                                   # the default dataset (config: default_dataset), PointGS + baseline
#   snakemake -j2 results/s3dis_area5/miou.json --config s3dis_root=/path/to/Stanford3dDataset_v1.2_Aligned_Version
#   snakemake -j2 results/demo/sweeps/scale_gate.tsv
#
# The logic lives in src/pointgs_stages; the rules are thin calls of its stages, one rule file per stage in
# data-flow order (workflow/rules/<stage>.smk: project.smk also holds partition, segment.smk the masks'
# diagnostics, baseline.smk the baseline's evaluation), with common.smk's shared input functions and path
# helpers first. This file holds only the workflow-wide declarations (config file, report, wildcard constraints),
# the includes and the default target. docs/ARCHITECTURE.md is the map, README.md the user's guide.

import os

from snakemake.utils import min_version

min_version("9.0")


# Found next to this Snakefile, so `snakemake -s /path/to/Snakefile -d /scratch/run` works from anywhere.
configfile: os.path.join(workflow.basedir, "config/config.yaml")


report: "workflow/report/workflow.rst"


wildcard_constraints:
    ds=r"[^/]+",
    sc=r"[^/]+",
    p=r"p\d+",


include: "workflow/rules/common.smk"
include: "workflow/rules/ingest.smk"
include: "workflow/rules/project.smk"
include: "workflow/rules/fit.smk"
include: "workflow/rules/render.smk"
include: "workflow/rules/segment.smk"
include: "workflow/rules/distill.smk"
include: "workflow/rules/cluster.smk"
include: "workflow/rules/align.smk"
include: "workflow/rules/transfer.smk"
include: "workflow/rules/group.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/baseline.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/sweep.smk"
include: "workflow/rules/ablation.smk"


rule all:
    input:
        f"results/{config['default_dataset']}/miou.json",
        f"results/{config['default_dataset']}/baseline/miou.json",
        f"results/{config['default_dataset']}/figures.done",
    default_target: True
