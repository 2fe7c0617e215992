# S3DIS Area 5, the paper's main benchmark (mIoU 49.3 / oAcc 76.6 / mAcc 66.1).
# root: Stanford3dDataset_v1.2_Aligned_Version (Area_5/<room>/Annotations/*.txt); set it with
#   --config s3dis_root=/path/to/Stanford3dDataset_v1.2_Aligned_Version
# The partial real room shipped beside this project: --config s3dis_root=../shared/data/s3dis_sample
s3dis_area5:
  format: s3dis
  root: "{s3dis_root}"
  scenes: "Area_5_*"
  classes: s3dis
  overrides:
    cluster: {scale_gate: 0.4}
