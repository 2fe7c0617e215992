# Ten distinct real ScanNet v2 rooms, one scan each (train split), in ../shared/data/scannet_sample, listed by its
# rooms.txt: two full scans (scene0000_00, scene0451_01) and eight of votenet's 50,000-point subsamples of their
# rooms (half to a third of a full scan's density). Every room is met once, as every room of ScanNet val is: the
# README's main ScanNet row. Same classes and overrides as scannet_val; not the val split.
#
# Tuning discipline (docs/RESULTS.md, "Ten rooms"): a grouping default is decided on the tuning half, grouped
# alone over seeds, and adopted only when it also wins on the checking half and on all ten. The halves are the
# rooms at even and at odd positions of rooms.txt, each with one of the two full-density scans:
#   tuning:   scene0000_00 scene0002_00 scene0005_00 scene0008_00 scene0010_00
#   checking: scene0001_00 scene0003_00 scene0006_00 scene0009_00 scene0451_01
# (python -m pointgs_stages.report.regroup results/scannet_rooms --scenes ... ; --curve for the rooms curve)
scannet_rooms:
  format: scannet
  root: "{scannet_sample_root}/scans"
  scenes: "{scannet_sample_root}/rooms.txt"
  classes: scannet20
  overrides:
    cluster: {scale_gate: 0.3}
