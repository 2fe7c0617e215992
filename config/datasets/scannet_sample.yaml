# Four real ScanNet v2 scans of two rooms (three scans of one apartment room and one of a second room, train split)
# in the raw layout, shipped beside this project in ../shared/data/scannet_sample (see its README). With one room
# only, the dataset-level grouping met the same floor, walls and furniture three times and overstated what a room it
# has never seen gets. Same classes and overrides as scannet_val; not the val split, so
# its numbers are a sample, not the benchmark. Point it elsewhere with --config scannet_sample_root=/path.
scannet_sample:
  format: scannet
  root: "{scannet_sample_root}/scans"
  scenes: "{scannet_sample_root}/scenes.txt"
  classes: scannet20
  overrides:
    cluster: {scale_gate: 0.3}
