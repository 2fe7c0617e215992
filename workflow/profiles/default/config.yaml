# Local runs (laptop, workstation): snakemake --workflow-profile workflow/profiles/default
cores: 2
printshellcmds: false
show-failed-logs: true
rerun-incomplete: true
# fit, render and distill ask gpu=1 when they will run their CUDA backend (backend: auto on a CUDA machine, or
# gsplat); one GPU means one such job at a time, while CPU stages keep running beside it.
resources:
  - gpu=1
