# Your own scan: a folder of PLY point clouds, one <scene>.ply per scene (vertex x y z red green blue, colours
# 0-255 or 0-1; other properties and faces are ignored). Point `root` at your folder (or copy this file and
# rename the key `my_scan`, the dataset's name) and run:
#   bash workflow/scripts/env.sh snakemake -j2 results/my_scan/classes.h5
# Shipped pointing at one real ScanNet scan in ../shared (unlabelled: its vh_clean_2.ply has no label property).
my_scan:
  format: ply
  root: ../shared/data/scannet_sample/scans/scene0000_00   # absolute, or relative to where snakemake runs
  scenes: [scene0000_00_vh_clean_2]     # file stems; leave out to take every .ply in root (or a glob: "room_*")
  classes: scannet20                    # K = the class count; or your own names in id order: [floor, wall, chair]
  # label_property: label               # a vertex property of integer class ids (into `classes`, -1 = ignore) is
                                        # the ground truth evaluate scores; `label` is read when present
  overrides:
    cluster: {scale_gate: 0.3}          # ScanNet's; 0.4 for S3DIS-like rooms
