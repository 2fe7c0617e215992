# ScanNet v2 validation split (paper: mIoU 36.7), 20 benchmark classes (NYU40 ids mapped to 0..19).
# root: the ScanNet v2 `scans` folder (<scene>/<scene>_vh_clean_2.ply and <scene>_vh_clean_2.labels.ply);
# scenes: the official split file. Set both with --config scannet_root=/path/to/scannet
scannet_val:
  format: scannet
  root: "{scannet_root}/scans"
  scenes: "{scannet_root}/scannetv2_val.txt"
  classes: scannet20
  overrides:
    cluster: {scale_gate: 0.3}
