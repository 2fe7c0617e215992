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
# and its rule's mem_mb (its record in pointgs_stages.pipeline.stages: about twice the measured peak, doubled on the
# retry),
# so a node holds as many jobs as it has cores. No cpus_per_task here: it would override every rule's threads.
default-resources:
  slurm_partition: "<partition>"
  slurm_account: "<account>"
  mem_mb: 1000
  runtime: 30
# Job groups: one submission per room for its chain, not one per job. `room` is a room's ingest and partition
# (group-components: that many rooms' in one submission); `scene` is a room's per-part stages and their merge, every
# part's project, fit, render, segment, distill, cluster and align and the room's transfer (the parts of a room
# meet at transfer, so they are one connected component: one submission per room). Inside a group job Snakemake runs
# the jobs in order, the parts side by side; the job asks Slurm for the sum over jobs that can run side by side and
# the most over those that run one after the other (CPUs, mem_mb, gpu), and the sum of the runtimes along the chain.
# ScanNet val: ~ 312 / 8 + 312 submissions and the dataset-level jobs, against ~ 2 x 312 + 7 x parts + 312 ungrouped.
# Locally (no profile) these groups do not exist. Delete `groups` to submit every job on its own.
groups:
  ingest: room
  partition: room
  project: scene
  fit: scene
  render: scene
  segment: scene
  distill: scene
  cluster: scene
  align: scene
  transfer: scene
group-components:
  room: 8
# The Gaussian stages run their CUDA backend (gsplat) where a GPU is allocated: ask for one per job, and host memory
# for the CUDA libraries on top of the CPU path's (docs/PERFORMANCE.md, Memory budgets). On a cluster without GPUs
# delete this block: the stages then run on the CPU within their rules' mem_mb. A group job's jobs must all name
# the same slurm_partition (Snakemake refuses a group of different string resources), so the whole `scene` group
# goes to the GPU partition.
set-resources:
  project:
    slurm_partition: "<gpu-partition>"
  fit:
    gpu: 1
    mem_mb: 8000
    slurm_partition: "<gpu-partition>"
  render:
    gpu: 1
    mem_mb: 8000
    slurm_partition: "<gpu-partition>"
  segment:
    slurm_partition: "<gpu-partition>"
  distill:
    gpu: 1
    mem_mb: 8000
    slurm_partition: "<gpu-partition>"
  cluster:
    slurm_partition: "<gpu-partition>"
  align:
    slurm_partition: "<gpu-partition>"
  transfer:
    slurm_partition: "<gpu-partition>"
