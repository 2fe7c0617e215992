# PointGS workflow configuration. Every key is validated against workflow/schemas/config.schema.yaml before any job
# runs; stage sections hold each stage's parameters (documented in the schema and in the stage's Config dataclass).
# Datasets are declared one per file in config/datasets/; a dataset may override any stage parameter
# (`overrides: {cluster: {scale_gate: 0.3}}`) and a results directory name may carry variant overrides
# (results/demo~cluster.scale_gate=0.3/miou.json), see docs/WORKFLOW.md, "Partial reruns" and "Variants".

# The dataset that `snakemake` with no target runs (PointGS + the geometric baseline).
default_dataset: demo
# portable: every job computes on x86-64-v3 (AVX2 + FMA) whatever the CPU, so the same commit gives the same bits on
# any x86-64 machine; native: each library uses the host's widest instructions (docs/WORKFLOW.md, Reproducibility).
numerics: portable
datasets_dir: config/datasets
# Roots referenced by the dataset files as "{s3dis_root}", "{scannet_root}" and "{scannet_sample_root}".
s3dis_root: data/s3dis/Stanford3dDataset_v1.2_Aligned_Version
scannet_root: data/scannet
scannet_sample_root: ../shared/data/scannet_sample

# The paper's main parameters, at their defaults (the schema documents every key of every stage).
project:
  trajectory: surround      # spiral orbit; or tiled
  num_views: 150            # V
  elevation_step_deg: 0.5   # Δelev per view
  azimuth_step_deg: 7.5     # Δazim per view
  width: 256                # paper: 770 x 770; 256 keeps fit and distill affordable on a CPU
  height: 256
render:
  consistency_check: true   # multi-view consistency pruning (an ablation row of the paper), on render's pass
segment:
  masker: graph             # weight-free default; sam with segment.sam_checkpoint for the paper's masks
cluster:
  scale_gate: 0.4           # S3DIS 0.4, ScanNet 0.3 (set in config/datasets/*.yaml)
  min_cluster_size: 40      # SAGA: 10 on a 2 % subset; 40 on >= 12000 samples is the same share of the sample
  cluster_selection_epsilon: 0.01
