# PointGS workflow configuration. Every key is validated against workflow/schemas/config.schema.yaml before any job
# runs; stage sections hold each stage's parameters (documented in the schema and in the stage's Config dataclass).
# Datasets are declared one per file in config/datasets/; a dataset may override any stage parameter
# (`overrides: {cluster: {scale_gate: 0.3}}`) and a results directory name may carry variant overrides
# (results/demo~cluster.scale_gate=0.3/miou.json), see README "Partial reruns and sweeps".

# The dataset that `snakemake` with no target runs (PointGS + the geometric baseline).
default_dataset: demo
datasets_dir: config/datasets
# Roots referenced by the dataset files as "{s3dis_root}" and "{scannet_root}".
s3dis_root: data/s3dis/Stanford3dDataset_v1.2_Aligned_Version
scannet_root: data/scannet
