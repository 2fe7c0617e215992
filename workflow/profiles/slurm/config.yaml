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
# Each job asks for its rule's threads as CPUs (1 for the per-part and per-scene jobs, 2 for the learned grouping)
# and its rule's mem_mb (MEM_MB in workflow/rules/common.smk: about twice the measured peak, doubled on the retry),
# so a node holds as many jobs as it has cores. No cpus_per_task here: it would override every rule's threads.
default-resources:
  slurm_partition: "<partition>"
  slurm_account: "<account>"
  mem_mb: 1000
  runtime: 30
# The Gaussian stages run their CUDA backend (gsplat) where a GPU is allocated: ask for one per job, and host memory
# for the CUDA libraries on top of the CPU path's ~1 GB. On a cluster without GPUs delete this block: the stages then
# run on the CPU within their rules' mem_mb.
set-resources:
  fit:
    gpu: 1
    mem_mb: 8000
    slurm_partition: "<gpu-partition>"
  render:
    gpu: 1
    mem_mb: 8000
    slurm_partition: "<gpu-partition>"
  distill:
    gpu: 1
    mem_mb: 8000
    slurm_partition: "<gpu-partition>"
