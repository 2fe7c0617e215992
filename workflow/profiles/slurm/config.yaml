# Slurm clusters, through snakemake-executor-plugin-slurm 2.x (pip install snakemake-executor-plugin-slurm):
#   snakemake --profile workflow/profiles/slurm results/s3dis_area5/miou.json
# Fill in slurm_partition / slurm_account (and the GPU partition) for your cluster.
executor: slurm
jobs: 50
latency-wait: 60
retries: 1
rerun-incomplete: true
show-failed-logs: true
# Clusters without Slurm accounting (no sacct) must poll squeue; keep MinJobAge well above the poll interval.
slurm-status-command: squeue
default-resources:
  slurm_partition: "<partition>"
  slurm_account: "<account>"
  mem_mb: 4000
  runtime: 30
  cpus_per_task: 2
# The Gaussian stages run their CUDA backend (gsplat) where a GPU is allocated: ask for one per job.
set-resources:
  fit:
    gpu: 1
    slurm_partition: "<gpu-partition>"
  render:
    gpu: 1
    slurm_partition: "<gpu-partition>"
  distill:
    gpu: 1
    slurm_partition: "<gpu-partition>"
